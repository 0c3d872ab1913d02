#!/usr/bin/env python
"""How large is a run's r_θ against the uncertainty penalty λ·U it is traded against? (issue 16 diagnostic)

For each run folder (its ``checkpoint.pt``: r_θ's weights and its config), r_θ over a fixed sample of dataset
pairs ``(s, a)`` against ``λ·U(s, a)`` on the same pairs under the run's world model (all members, as the model
rollouts compute it; the run's config's penalty kind and λ). The loss of ML-IRL is a difference of means and
leaves r_θ's scale free, so this ratio is what decides whether the penalty or r_θ shapes the policy. Reads no
true reward. Writes JSON and a Markdown table:

    python benchmarks/diagnostics/reward_spread.py --runs runs/stability/halfcheetah-mlirl/*/halfcheetah-medium-expert-mlirl-d5-s0 \\
        --world-model ~/.cache/torchrl_mlirl/datasets/halfcheetah/world_models/halfcheetah-medium-expert-E7-8b566d67c0.pt \\
        --dataset ~/.cache/torchrl_mlirl/datasets/halfcheetah/medium-expert --out benchmarks/diagnostics/halfcheetah_reward_spread
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def spread(run: Path, obs: torch.Tensor, act: torch.Tensor, u: dict, wm) -> dict:
    """r_θ's mean and std over the pairs, and its std over the mean of the run's own λ·U, for the run in folder
    ``run`` (``u``: U per penalty kind, filled on first use)."""
    from tensordict import TensorDict

    from torchrl_mlirl.checkpoint import safe_load
    from torchrl_mlirl.envs.penalty import pair_uncertainty
    from torchrl_mlirl.evaluation import load_reward

    reward, cfg = load_reward(run)
    if cfg["penalty"] not in u:
        u[cfg["penalty"]] = pair_uncertainty(wm, obs, act, cfg["penalty"], elites_only=False)
    lam_u = cfg["penalty_coef"] * u[cfg["penalty"]]
    state = safe_load(run / "checkpoint.pt")["state"]
    with torch.no_grad():
        r = reward(TensorDict(observation=obs, action=act, batch_size=[obs.shape[0]]))["learned_reward"].reshape(-1)
    return {"run": str(run), "iteration": state["iteration"], "reward_steps": state["reward_steps"],
            "penalty": cfg["penalty"], "penalty_coef": cfg["penalty_coef"], "penalty_mean": float(lam_u.mean()),
            "penalty_median": float(lam_u.median()), "reward_mean": float(r.mean()), "reward_std": float(r.std()),
            "std_over_mean_penalty": float(r.std() / lam_u.mean())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", required=True, help="run folders (each with a checkpoint.pt)")
    p.add_argument("--world-model", required=True, help="the world model the runs trained in")
    p.add_argument("--dataset", required=True, help="the runs' dataset folder")
    p.add_argument("--pairs", type=int, default=20_000, help="dataset pairs sampled (seed 0)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", required=True, help="writes <out>.json and <out>.md")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from torchrl_mlirl.checkpoint import safe_load
    from torchrl_mlirl.data.datasets import load_transitions
    from torchrl_mlirl.modules import GaussianEnsemble

    runs = [Path(r) for r in args.runs]
    cfg = safe_load(runs[0] / "checkpoint.pt")["config"]
    data = load_transitions(args.dataset, cfg["task"])
    idx = torch.randperm(data.shape[0], generator=torch.Generator().manual_seed(0))[: args.pairs]
    obs, act = data["observation"][idx], data["action"][idx]
    wm = GaussianEnsemble.load(args.world_model)
    u = {}
    rows = [spread(r, obs, act, u, wm) for r in runs]
    out = {"world_model": args.world_model, "dataset": args.dataset, "pairs": int(obs.shape[0]), "runs": rows}
    Path(args.out).with_suffix(".json").write_text(json.dumps(out, indent=2) + "\n")
    md = [f"# r_θ's spread against λ·U over {out['pairs']:,} dataset pairs", "",
          f"Each run's own λ·U (its penalty kind and λ, all members, as its model rollouts compute it) over the same "
          f"pairs. World model `{args.world_model}`.", "",
          "| run | iteration | reward steps | λ·U mean (median) | mean r_θ | std r_θ | std r_θ ÷ mean λ·U |",
          "|---|---|---|---|---|---|---|"]
    md += [f"| `{Path(r['run']).parent.name}/{Path(r['run']).name}` | {r['iteration']} | {r['reward_steps']} | "
           f"{r['penalty_mean']:.2f} ({r['penalty_median']:.2f}), {r['penalty']} λ {r['penalty_coef']} | "
           f"{r['reward_mean']:.2f} | {r['reward_std']:.2f} | {r['std_over_mean_penalty']:.2f} |" for r in rows]
    md += ["", "Reproduce:", "", "    python benchmarks/diagnostics/reward_spread.py --runs " + " ".join(args.runs)
           + f" --world-model {args.world_model} --dataset {args.dataset} --out {args.out}", ""]
    Path(args.out).with_suffix(".md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
