#!/usr/bin/env python
"""How often do the elites disagree on a fall? What ``termination_rule="any_elite"`` changes (issue 16 diagnostic)

Two measurements on a world model and a task's termination function (its hand-written one):

1. **Dataset transitions** (``--pairs`` of them, drawn at random): each real ``(s, a)`` stepped once through the
   ensemble; the share whose next state terminates by the ``sampled`` rule (one random elite's sample, what the
   rollouts move to) and by ``any_elite`` (any elite's own sample), against the dataset's own terminal flag: recall
   on the terminal transitions, false alarms on the others.
2. **The run's policy in the model** (with ``--run``): ``--starts`` rollouts of ``--horizon`` steps (default: the
   run's) from dataset states, actions sampled from the stochastic policy as SAC's collection does, moving to the
   sampled elite's state; per step, whether the sampled state terminates and whether any elite's does. A rollout
   *ends* at its first such step, so the table gives the share of rollouts that end, and the steps they last,
   under either rule on the same states.

    python benchmarks/diagnostics/termination_rule.py --task hopper \\
        --world-model ~/.cache/torchrl_mlirl/datasets/hopper/world_models/hopper-medium-expert-E7-rew-d96a7f94d0.pt \\
        --dataset ~/.cache/torchrl_mlirl/datasets/hopper/medium-expert \\
        --run runs/stability/hopper-oracle/real_ratio05_critic_ln/hopper-medium-expert-oracle-d5-s0 \\
        --out benchmarks/diagnostics/termination_rule_hopper
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


@torch.no_grad()
def step_terminations(wm, term, obs: torch.Tensor, action: torch.Tensor, generator: torch.Generator):
    """One ensemble step of ``obs [B, d]``, ``action [B, a]``: the sampled next state ``[B, d]`` and whether it,
    and whether any elite's own sample, terminates (``[B]`` bool each)."""
    from torchrl_mlirl.envs.model_env import rollout_terminations

    out = wm.sample_step(obs, action, generator=generator, all_members=True)
    nxt = out["next_observation"]
    sampled, any_elite = (rollout_terminations(term, nxt, out, wm.elites, rule).reshape(-1)
                          for rule in ("sampled", "any_elite"))
    return nxt, sampled, any_elite


def dataset_rates(wm, term, data, pairs: int, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(data.shape[0], generator=g)[:pairs]
    terminal = data["next", "terminated"][idx].reshape(-1).bool()
    _, sampled, any_elite = step_terminations(wm, term, data["observation"][idx], data["action"][idx], g)
    out = {"pairs": int(idx.numel()), "terminal": int(terminal.sum())}
    for name, t in (("sampled", sampled), ("any_elite", any_elite)):
        out[name] = {"rate": float(t.float().mean()),
                     "recall": float(t[terminal].float().mean()) if terminal.any() else None,
                     "false_alarm": float(t[~terminal].float().mean())}
    return out


@torch.no_grad()
def rollout_rates(wm, term, actor, starts: torch.Tensor, horizon: int, seed: int) -> dict:
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    g = torch.Generator().manual_seed(seed)
    obs = starts
    alive = {"sampled": torch.ones(len(obs), dtype=torch.bool), "any_elite": torch.ones(len(obs), dtype=torch.bool)}
    length = {k: torch.full((len(obs),), horizon) for k in alive}
    for t in range(horizon):
        with set_exploration_type(ExplorationType.RANDOM):
            act = actor(TensorDict(observation=obs, batch_size=[len(obs)]))["action"]
        obs, sampled, any_elite = step_terminations(wm, term, obs, act, g)
        for k, ends in (("sampled", sampled), ("any_elite", any_elite)):
            new = alive[k] & ends
            length[k][new] = t + 1
            alive[k] &= ~ends
    return {"starts": len(starts), "horizon": horizon,
            **{k: {"ended": float((~alive[k]).float().mean()), "mean_steps": float(length[k].float().mean())}
               for k in alive}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, help="a task with a hand-written termination (hopper, walker2d, ...)")
    p.add_argument("--world-model", required=True)
    p.add_argument("--dataset", required=True)
    p.add_argument("--run", default=None, help="a run folder whose final policy rolls out in the model")
    p.add_argument("--pairs", type=int, default=50_000)
    p.add_argument("--starts", type=int, default=5_000)
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output path without suffix (.json and .md are written)")
    a = p.parse_args(argv)

    from torchrl_mlirl.data import load_transitions
    from torchrl_mlirl.envs.termination import get_termination_fn
    from torchrl_mlirl.modules import GaussianEnsemble

    torch.manual_seed(a.seed)
    wm = GaussianEnsemble.load(a.world_model)
    term = get_termination_fn(a.task)
    data = load_transitions(a.dataset, task=a.task)
    res = {"task": a.task, "world_model": Path(a.world_model).name, "dataset": a.dataset,
           "dataset_pairs": dataset_rates(wm, term, data, a.pairs, a.seed)}
    if a.run:
        from torchrl_mlirl.evaluation import load_actor

        actor, cfg = load_actor(a.run)
        horizon = a.horizon or int(cfg["horizon"])
        g = torch.Generator().manual_seed(a.seed + 1)
        starts = data["observation"][torch.randint(data.shape[0], (a.starts,), generator=g)]
        res["run"] = a.run
        res["policy_rollouts"] = rollout_rates(wm, term, actor, starts, horizon, a.seed + 2)
    out = Path(a.out)
    out.with_suffix(".json").write_text(json.dumps(res, indent=2) + "\n")
    d = res["dataset_pairs"]
    lines = [f"# Termination rules on `{res['world_model']}` ({a.task})", "",
             "Reproduce: `python benchmarks/diagnostics/" + Path(__file__).name + " " + " ".join(
                 f"--{k.replace('_', '-')} {v}" for k, v in vars(a).items() if v is not None) + "`", "",
             (f"Dataset transitions: {d['pairs']} drawn at random, {d['terminal']} of them terminal in the data. "
              "Each stepped once through the ensemble."), "",
             "| rule | terminates | recall on terminal transitions | false alarms on the others |", "|---|---|---|---|"]
    for k in ("sampled", "any_elite"):
        r = d[k]
        rec = "–" if r["recall"] is None else f"{r['recall']:.1%}"
        lines.append(f"| {k} | {r['rate']:.3%} | {rec} | {r['false_alarm']:.3%} |")
    if "policy_rollouts" in res:
        r = res["policy_rollouts"]
        lines += ["", (f"The final policy of `{a.run}` in the model: {r['starts']} rollouts of {r['horizon']} steps "
                       "from dataset states (stochastic actions), moving to the sampled elite's state."), "",
                  "| rule | rollouts that end | mean steps |", "|---|---|---|"]
        lines += [f"| {k} | {r[k]['ended']:.2%} | {r[k]['mean_steps']:.1f} |" for k in ("sampled", "any_elite")]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
