#!/usr/bin/env python
"""The learned termination predictor against the dataset's terminal flags, next to the hand-written function.

For each task's dataset in the cache (``<cache>/<task>/<dataset-type>``; a task without one is skipped with
a note), holds out a seeded share of the EPISODES (``--test-fraction``; rows of one episode stay together, so
no test state has a near-copy in the training data), fits a ``TerminationPredictor`` (next observation only,
its own stratified holdout for early stopping and the max-F1 threshold) on the rest, capped to ``--max-train``
random transitions, and scores on the held-out transitions against their ``("next", "terminated")`` flags:
precision, recall and F1 of each predictor variant (``--coordinate-units``, ``--pos-weights``, ``--faces``)
and, as the reference, of the task's hand-written function. Writes JSON and a Markdown table:

    python benchmarks/diagnostics/learned_termination.py --tasks hopper walker2d --threads 1 \\
        --out benchmarks/diagnostics/learned_termination

The states that matter are those of the model's rollouts, where the policy goes beyond the data. With
``--model-runs`` (run folders of the task, and ``--world-model``, the file they trained in), each run's final
policy is rolled out in that world model from ``--rollouts`` random dataset states for ``--steps`` steps,
deterministic and stochastic, ending where ``--rollout-termination`` (the predictor file the runs used; default:
the hand-written function) ends them, as in their training; every variant is also scored on the states
reached, against the hand-written function's verdict on them.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import torch


def episode_split(td, test_fraction: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(train_rows, test_rows)``: a seeded share of the episodes (``td["episode"]``) held out whole; a
    dataset without episode ids is split by rows."""
    g = torch.Generator().manual_seed(seed)
    n = td.shape[0]
    if "episode" not in td:
        perm = torch.randperm(n, generator=g)
        k = round(test_fraction * n)
        return perm[k:], perm[:k]
    ep = td["episode"].reshape(n)
    ids = torch.unique(ep)
    test_ids = ids[torch.randperm(len(ids), generator=g)[: max(1, round(test_fraction * len(ids)))]]
    is_test = torch.isin(ep, test_ids)
    return (~is_test).nonzero().squeeze(-1), is_test.nonzero().squeeze(-1)


def variant_name(units: int, pos_weight: float | None, faces: bool) -> str:
    weight = "balanced" if pos_weight is None else f"pos_weight {pos_weight:g}"
    return (f"{'MLP + ' + str(units) + ' coordinate units' if units else 'MLP alone'}, {weight}, "
            f"{'faces' if faces else 'no faces'}")


@torch.no_grad()
def model_states(runs: list[str], world_model: str, termination: str | None, starts: torch.Tensor, steps: int,
                 seed: int) -> tuple[torch.Tensor, torch.Tensor, list[dict]]:
    """The next states ``[M, d]`` of each run's final policy in the world model (see the module docstring),
    the hand-written function's verdict on them ``[M]``, and per run and exploration mode the rollouts the
    hand-written function ends and those the rollout termination ends."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_mlirl.envs import EnsembleModelEnv, rollout_until_done
    from torchrl_mlirl.envs.termination import get_termination_fn
    from torchrl_mlirl.evaluation import load_actor
    from torchrl_mlirl.modules import GaussianEnsemble, TerminationPredictor

    wm = GaussianEnsemble.load(world_model)
    predictor = TerminationPredictor.load(termination) if termination else None
    n = len(starts)
    states, flags, counts = [], [], []
    for i, run in enumerate(runs):
        actor, cfg = load_actor(run)
        hand = get_termination_fn(cfg["task"])
        ends = predictor or hand
        for mode in (ExplorationType.DETERMINISTIC, ExplorationType.RANDOM):
            env = EnsembleModelEnv(wm, starts, [n], termination=ends, uncertainty_kinds=(), seed=seed + i)
            td = env.reset(TensorDict(observation=starts, batch_size=[n]), set_state=True)
            with set_exploration_type(mode):
                out = rollout_until_done(env, actor, td, steps)
            valid = out["mask"]
            nxt = out["next", "observation"]
            terminal = hand(nxt.flatten(0, 1)).reshape(valid.shape)
            states.append(nxt.transpose(0, 1)[valid.T])  # time-major, as the steps were taken
            flags.append(terminal.T[valid.T])
            hand_ended = (terminal & valid).any(1)
            ended = (out["next", "done"].reshape(valid.shape) & valid).any(1)
            counts.append({"run": run, "mode": str(mode).split(".")[-1].lower(),
                           "ended_by_hand_written": int(hand_ended.sum()), "ended": int(ended.sum())})
    return torch.cat(states), torch.cat(flags), counts


def run_task(task: str, a) -> dict:
    from torchrl_mlirl.data import default_cache_dir, load_transitions
    from torchrl_mlirl.envs.termination import LEARNED, get_termination_fn
    from torchrl_mlirl.modules import TerminationFitConfig, TerminationPredictor
    from torchrl_mlirl.modules.termination import binary_scores
    from torchrl_mlirl.tasks import get_task

    spec = get_task(task)
    path = default_cache_dir() / spec.name / a.dataset_type
    if not path.exists():
        print(f"note: {spec.name}: no dataset at {path}; skipped", flush=True)
        return {"task": spec.name, "dataset": str(path), "skipped": "no dataset in the cache"}
    td = load_transitions(path, task=spec.name)
    train_rows, test_rows = episode_split(td, a.test_fraction, a.seed)
    if a.max_train is not None and len(train_rows) > a.max_train:
        g = torch.Generator().manual_seed(a.seed + 1)
        train_rows = train_rows[torch.randperm(len(train_rows), generator=g)[: a.max_train]]
    train, test = td[train_rows], td[test_rows]
    flags = test["next", "terminated"].reshape(-1)
    model = None
    if a.model_runs and spec.termination != LEARNED:
        g = torch.Generator().manual_seed(a.seed + 2)
        starts = td["observation"][torch.randperm(td.shape[0], generator=g)[: a.rollouts]]
        model_obs, model_flags, rollouts = model_states(a.model_runs, a.world_model, a.rollout_termination,
                                                        starts, a.steps, a.seed)
        model = {"states": len(model_obs), "terminal": int(model_flags.sum()), "rollouts": rollouts}
    out = {"task": spec.name, "dataset": str(path), "transitions": td.shape[0],
           "positives": int(td["next", "terminated"].sum()), "train_size": len(train_rows),
           "train_positives": int(train["next", "terminated"].sum()), "test_size": len(test_rows),
           "test_positives": int(flags.sum()), "variants": []}
    if spec.termination != LEARNED:
        hand = get_termination_fn(spec.termination)(test["next", "observation"])
        out["hand_written"] = {"function": spec.termination,
                               **dict(zip(("precision", "recall", "f1"), binary_scores(hand, flags)))}
    if model is not None:
        out["model_states"] = model
    for units in a.coordinate_units:
        for weight in a.pos_weights:
            for faces in a.faces:
                pos_weight = None if weight == "balanced" else float(weight)
                pred = TerminationPredictor(spec.obs_dim, hidden=a.hidden, coordinate_units=units)
                t = time.perf_counter()
                report = pred.fit(train, TerminationFitConfig(seed=a.seed, pos_weight=pos_weight,
                                                              faces=faces == "on"))
                fit_s = time.perf_counter() - t
                t = time.perf_counter()
                learned = pred(test["next", "observation"])
                v = {"name": variant_name(units, pos_weight, faces == "on"), "coordinate_units": units,
                     "pos_weight": pos_weight, "faces": faces == "on",
                     **dict(zip(("precision", "recall", "f1"), binary_scores(learned, flags))), "fit_s": fit_s,
                     "predict_s": time.perf_counter() - t,
                     "fit_report": {k: v for k, v in report.to_dict().items() if k != "history"}}
                if "hand_written" in out:
                    v["agreement_with_hand_written"] = float((hand == learned).float().mean())
                if model is not None:
                    v["model_states"] = dict(zip(("precision", "recall", "f1"),
                                                 binary_scores(pred(model_obs), model_flags)))
                out["variants"].append(v)
                print(json.dumps({"task": spec.name, **{k: v[k] for k in ("name", "precision", "recall", "f1",
                                                                            "fit_s")},
                                  "model_states": v.get("model_states")}), flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["hopper", "walker2d"])
    p.add_argument("--dataset-type", default="medium-expert")
    p.add_argument("--test-fraction", type=float, default=0.2,
                   help="share of the episodes held out for scoring")
    p.add_argument("--max-train", type=int, default=None,
                   help="cap on the training transitions (a random subset of the non-test episodes' rows)")
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    p.add_argument("--coordinate-units", type=int, nargs="+", default=[16],
                   help="predictor variants: CoordinateUnits per coordinate (0: the MLP alone)")
    p.add_argument("--pos-weights", nargs="+", default=["1"],
                   help="predictor variants: BCE weights of the terminal rows, or 'balanced'")
    p.add_argument("--faces", nargs="+", choices=("on", "off"), default=["on"],
                   help="predictor variants: with or without faces (TerminationFitConfig.faces)")
    p.add_argument("--model-runs", nargs="*", default=[],
                   help="run folders whose final policies' model rollouts give the states scored too")
    p.add_argument("--world-model", default=None, help="with --model-runs: the world model file they trained in")
    p.add_argument("--rollout-termination", default=None,
                   help="with --model-runs: the predictor file that ended their rollouts (default: the hand-written)")
    p.add_argument("--rollouts", type=int, default=2000, help="with --model-runs: rollouts per run and mode")
    p.add_argument("--steps", type=int, default=100, help="with --model-runs: steps per rollout")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="benchmarks/diagnostics/learned_termination")
    a = p.parse_args(argv)
    if a.model_runs and not a.world_model:
        p.error("--model-runs needs --world-model")
    torch.set_num_threads(a.threads)
    results = [run_task(task, a) for task in a.tasks]
    command = ("python benchmarks/diagnostics/learned_termination.py "
               + shlex.join(sys.argv[1:] if argv is None else argv))
    out = {"command": command, "dataset_type": a.dataset_type, "test_fraction": a.test_fraction,
           "max_train": a.max_train, "hidden": a.hidden, "seed": a.seed, "threads": a.threads,
           "torch": torch.__version__, "results": results}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out + ".json").write_text(json.dumps(out, indent=2) + "\n")

    rows = [("| task | termination | terminal rows (train / test) | precision | recall | F1 | model states: "
             "precision / recall / F1 | threshold (logit) | faces | steps (epochs) | fit s |"),
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    notes = []

    def on_model(v: dict | None) -> str:
        return "" if v is None else f"{v['precision']:.3f} / {v['recall']:.3f} / {v['f1']:.3f}"

    def faces(fr: dict) -> str:
        return ", ".join(f"x{f['coordinate']} {'<' if f['side'] == 'low' else '>'} {f['bound']:.3g} "
                         f"({f['terminals_beyond']})" for f in fr.get("faces", [])) or "none"

    for r in results:
        if "skipped" in r:
            notes.append(f"- {r['task']}: skipped ({r['skipped']}: `{r['dataset']}`).")
            continue
        counts = f"{r['train_positives']} / {r['test_positives']}"
        if "hand_written" in r:
            hw = r["hand_written"]
            ref = on_model({"precision": 1.0, "recall": 1.0, "f1": 1.0}) if "model_states" in r else ""
            rows.append(f"| {r['task']} | hand-written `{hw['function']}` (reference) | {counts} | "
                        f"{hw['precision']:.3f} | {hw['recall']:.3f} | {hw['f1']:.3f} | {ref} | | | | |")
        for v in r["variants"]:
            fr = v["fit_report"]
            rows.append(f"| {r['task']} | learned: {v['name']} | {counts} | {v['precision']:.3f} | "
                        f"{v['recall']:.3f} | {v['f1']:.3f} | {on_model(v.get('model_states'))} | "
                        f"{fr['threshold']:.2f} | {faces(fr)} | {fr['steps']} ({fr['epochs']:.0f}) | "
                        f"{v['fit_s']:.0f} |")
        if "model_states" in r:
            ms = r["model_states"]
            ends = "; ".join(f"`{Path(x['run']).name}` {x['mode']}: {x['ended_by_hand_written']} / {x['ended']}"
                             for x in ms["rollouts"])
            notes.append(f"- {r['task']}, model states: {ms['states']} next states of the final policies of "
                         f"{len(a.model_runs)} runs in `{Path(a.world_model).name}` ({a.rollouts} rollouts of up "
                         f"to {a.steps} steps per run and mode, ended by "
                         f"`{Path(a.rollout_termination).name if a.rollout_termination else 'the hand-written function'}`"
                         f"), {ms['terminal']} of them terminal by the hand-written function; rollouts the "
                         f"hand-written function would have ended / rollouts ended: {ends}.")
    sizes = "; ".join(f"{r['task']}: {r['train_size']} train / {r['test_size']} test transitions"
                      for r in results if "skipped" not in r)
    cap = (f"the training set is capped to {a.max_train} random transitions of the non-test episodes"
           if a.max_train is not None else "the predictors are fitted on all the non-test episodes' rows")
    md = (f"# A learned termination against the dataset's flags\n\n`{a.dataset_type}` datasets of the cache "
          f"({sizes}). {round(100 * a.test_fraction)}% of the episodes (seed {a.seed}) are held out and "
          f"scored; {cap}, of which the fit's own stratified 20% holdout picks the early stop and the max-F1 "
          f"threshold. Predictor: a {'×'.join(map(str, a.hidden))} ReLU MLP on the normalised next "
          f"observation (and, with coordinate units, on `CoordinateUnits` of it), BCE, the default "
          f"`TerminationFitConfig` otherwise. Precision, recall and F1 on the held-out transitions against "
          f"their `terminated` flags; the hand-written function (`torchrl_mlirl.envs.termination`) is the "
          f"reference. {a.threads} thread(s), torch {torch.__version__}.\n\n" + "\n".join(rows) + "\n"
          + ("\n" + "\n".join(notes) + "\n" if notes else "") + f"\nReproduce:\n\n    {command}\n")
    Path(a.out + ".md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
