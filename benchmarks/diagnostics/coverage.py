#!/usr/bin/env python
"""Are the real states a run's final policy visits covered by what SAC trained on? (issue 16 diagnostic)

Plays the run's final policy (deterministic) in the real env and measures, for every real state, the distance to
its nearest neighbour in three sets of states, each standardised by the dataset's per-dimension mean and std and
subsampled to the same size (``--reference-size``; a nearest-neighbour distance shrinks as its set grows):

- ``D``: the dataset's observations;
- ``M``: the run's model buffer at its last checkpoint (SAC's model rollouts of the last ``model_retain_iters``
  iterations, ``horizon`` steps each from dataset states);
- ``I``: ``--init-rollouts`` model rollouts of the same policy (stochastic, as the collector runs it) of
  ``--init-horizon`` steps from real initial states, through the run's world model: what SAC would see if its
  rollouts also started where the real episodes start.

Per episode and per span of steps (``--phases``), the mean distance to each set; then the means over the failing
episodes (a fall: the task's termination function on a real next state) and over the others. A span where every
episode is far from ``M`` is a region the critics never trained on; a far ``I`` too says that starting model
rollouts from initial states would not reach it either (the model's open-loop path differs from the real one).

    python benchmarks/diagnostics/coverage.py --run runs/stability/walker2d-mlirl/<row>/<cell> \\
        --world-model ~/.cache/torchrl_mlirl/datasets/walker2d/world_models/walker2d-medium-expert-E7-b53c23bf36.pt \\
        --dataset ~/.cache/torchrl_mlirl/datasets/walker2d/medium-expert --out benchmarks/diagnostics/walker2d_coverage
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def nearest_distance(query: torch.Tensor, reference: torch.Tensor, chunk: int = 512) -> torch.Tensor:
    """``[N]`` Euclidean distance of each row of ``query [N, d]`` to its nearest row of ``reference [M, d]``.

    >>> nearest_distance(torch.tensor([[0.0, 0.0], [3.0, 4.0]]), torch.tensor([[0.0, 1.0], [3.0, 4.0]])).tolist()
    [1.0, 0.0]
    """
    if query.dim() != 2 or reference.dim() != 2 or query.shape[1] != reference.shape[1] or reference.shape[0] == 0:
        raise ValueError(f"need [N, d] queries and a non-empty [M, d] reference, got {tuple(query.shape)}, "
                         f"{tuple(reference.shape)}")
    return torch.cat([torch.cdist(query[i:i + chunk], reference).amin(1) for i in range(0, query.shape[0], chunk)])


@torch.no_grad()
def initial_state_rollouts(world_model, actor, inits: torch.Tensor, horizon: int, termination: str,
                           seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """States ``[K, d]`` of model rollouts of ``actor`` (stochastic) from ``inits [R, d]``, up to ``horizon`` steps
    each (a rollout stops at its first terminal step), and the rollouts' lengths ``[R]``."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_mlirl.envs import EnsembleModelEnv, rollout_until_done

    env = EnsembleModelEnv(world_model, inits, [inits.shape[0]], termination, seed=seed, uncertainty_kinds=())
    td = env.reset(TensorDict(observation=inits, batch_size=env.batch_size), set_state=True)
    with set_exploration_type(ExplorationType.RANDOM):
        steps = rollout_until_done(env, actor, td, horizon)
    mask = steps["mask"]
    return steps["observation"].transpose(0, 1)[mask.T], mask.sum(1)  # time-major: step 0 of every rollout first


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a run folder with its checkpoint.pt (ML-IRL, CLARE, the oracle)")
    p.add_argument("--world-model", required=True, help="the run's world model file (<cache>/<task>/world_models/*.pt)")
    p.add_argument("--dataset", required=True, help="the run's dataset folder")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10_000_000, help="env seed (the default of evaluate_policy.py)")
    p.add_argument("--init-rollouts", type=int, default=500)
    p.add_argument("--init-horizon", type=int, default=400)
    p.add_argument("--reference-size", type=int, default=100_000,
                   help="states drawn from each of D, M and I (at most what I holds)")
    p.add_argument("--phases", type=int, nargs="+", default=[0, 50, 100, 150, 200, 250, 300, 1000])
    p.add_argument("--out", required=True, help="output path without suffix (.json and .md are written)")
    a = p.parse_args(argv)
    if len(a.phases) < 2 or any(lo >= hi for lo, hi in zip(a.phases[:-1], a.phases[1:])):
        p.error(f"--phases takes two or more increasing step boundaries, got {a.phases}")
    torch.set_num_threads(1)

    from torchrl_mlirl.checkpoint import safe_load
    from torchrl_mlirl.data import load_transitions
    from torchrl_mlirl.envs import make_real_env
    from torchrl_mlirl.envs.termination import get_termination_fn
    from torchrl_mlirl.evaluation import evaluate_policy, load_actor
    from torchrl_mlirl.modules import GaussianEnsemble

    run = Path(a.run)
    actor, cfg = load_actor(run)
    task = cfg["task"]
    wm = GaussianEnsemble.load(a.world_model)
    data = load_transitions(a.dataset, task=task)["observation"]
    if wm.obs_dim != data.shape[1]:
        raise SystemExit(f"{a.world_model} predicts {wm.obs_dim}-dim states; {a.dataset} holds {data.shape[1]}-dim ones")
    buffer = safe_load(run / "checkpoint.pt")["model_buffer"]["observation"]  # the filled part (model_buffer_len)
    mu, sd = data.mean(0), data.std(0).clamp_min(1e-6)

    env = make_real_env(task, seed=a.seed + 1)  # real initial states for I, apart from the scored episodes' seeds
    inits = torch.stack([env.reset()["observation"] for _ in range(a.init_rollouts)])
    env.close()
    init_states, init_lengths = initial_state_rollouts(wm, actor, inits, a.init_horizon, task, a.seed)
    n = min(a.reference_size, init_states.shape[0], buffer.shape[0], data.shape[0])
    g = torch.Generator().manual_seed(0)
    refs = {name: (x[torch.randperm(x.shape[0], generator=g)[:n]] - mu) / sd
            for name, x in (("D", data), ("M", buffer), ("I", init_states))}

    env = make_real_env(task, seed=a.seed)
    res = evaluate_policy(env, actor, a.episodes, deterministic=True, keep_rollouts=True)
    env.close()
    term = get_termination_fn(task)
    spans = list(zip(a.phases[:-1], a.phases[1:]))
    episodes = []
    for ret, td in zip(res.returns, res.extra["rollouts"]):
        obs = (td["observation"] - mu) / sd
        dist = {k: nearest_distance(obs, ref) for k, ref in refs.items()}
        fell = bool(term(td["next", "observation"]).any())
        episodes.append({"return": ret, "length": obs.shape[0], "fell": fell,
                         "spans": [{"steps": [lo, hi], **{k: float(v[lo:hi].mean()) for k, v in dist.items()}}
                                   for lo, hi in spans if lo < obs.shape[0]]})

    def group_means(eps):
        return [{"steps": [lo, hi], "episodes": len(rows),
                 **{k: sum(r[k] for r in rows) / len(rows) for k in refs}}
                for i, (lo, hi) in enumerate(spans)
                if (rows := [e["spans"][i] for e in eps if len(e["spans"]) > i])]

    out = {"run": str(run), "world_model": str(a.world_model), "dataset": str(a.dataset), "task": task,
           "seed": a.seed, "reference_size": n, "model_buffer_states": int(buffer.shape[0]),
           "init_rollouts": a.init_rollouts, "init_horizon": a.init_horizon,
           "init_rollout_lengths_mean": float(init_lengths.float().mean()),
           "init_rollouts_full_length": int((init_lengths == a.init_horizon).sum()),
           "episodes": episodes,
           "fell": group_means([e for e in episodes if e["fell"]]),
           "stood": group_means([e for e in episodes if not e["fell"]])}
    path = Path(a.out)
    path.with_suffix(".json").write_text(json.dumps(out, indent=2) + "\n")
    path.with_suffix(".md").write_text(markdown(out) + "\n")
    print(markdown(out))
    return 0


def markdown(out: dict) -> str:
    eps = out["episodes"]
    fell = sum(e["fell"] for e in eps)
    spans = [f"{s['steps'][0]}-{s['steps'][1]}" for s in (out["stood"] or out["fell"])]
    lines = [f"# Coverage of the final policy's real states: `{out['run']}`", "",
             (f"{len(eps)} deterministic real episodes (seed {out['seed']}), {fell} of them fall. Each cell: the mean "
              f"distance of the episode's real states in that span of steps to the nearest state of D (the dataset) / "
              f"M (the run's model buffer, {out['model_buffer_states']:,} states) / I ({out['init_rollouts']} model "
              f"rollouts of the policy from real initial states, up to {out['init_horizon']} steps, mean length "
              f"{out['init_rollout_lengths_mean']:.0f}, {out['init_rollouts_full_length']} full length), in the "
              f"dataset's standardised units, each set subsampled to {out['reference_size']:,} states."), "",
             "| episodes | " + " | ".join(spans) + " |", "|" + "---|" * (len(spans) + 1)]
    for name in ("stood", "fell"):
        if out[name]:
            n = out[name][0]["episodes"]
            cells = [f"{s['D']:.2f} / {s['M']:.2f} / {s['I']:.2f}" for s in out[name]]
            lines.append(f"| {name} ({n}) | " + " | ".join(cells + ["–"] * (len(spans) - len(cells))) + " |")
    lines += ["", "Per episode (D / M / I):", "", "| episode | return | steps | fell | " + " | ".join(spans) + " |",
              "|" + "---|" * (len(spans) + 4)]
    for i, e in enumerate(eps):
        cells = [f"{s['D']:.2f} / {s['M']:.2f} / {s['I']:.2f}" for s in e["spans"]]
        lines.append(f"| {i} | {e['return']:.1f} | {e['length']} | {'yes' if e['fell'] else 'no'} | "
                     + " | ".join(cells + ["–"] * (len(spans) - len(cells))) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
