#!/usr/bin/env python
"""Score a trained run's policy again in the real MuJoCo env, e.g. with more episodes than its training-time
evaluations (5 by default), on evaluation seeds distinct from those.

    python scripts/evaluate_policy.py runs/hopper-medium-expert-mlirl-d5-s0 --episodes 20

Works for the run folders of every method here (ML-IRL, oracle, transfer, BC, IQ-Learn, ValueDICE). Prints the
mean ± standard error and writes ``<run>/eval_<N>ep_s<seed>.json`` (returns, lengths, % of the demonstrator's
return from the run's ``summary.json`` if present, D4RL-normalised score).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a run folder (or its checkpoint.pt)")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=None,
                   help="evaluation env seed (default: 10,000,000 + the run's seed). Training evaluations seed "
                        "episode i of the evaluation after step t 7,000,000 + (seed * 2**20 + t) * episodes + i "
                        "(torchrl_mlirl.evaluation.evaluation_seed): with --episodes 1 and that seed, the training "
                        "evaluation's episode i again")
    p.add_argument("--task", default=None, help="override the task of the run's config")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of tanh(loc)")
    p.add_argument("--which", default="final", choices=["final", "selected"],
                   help="final: the run's last policy; selected: the final window's policy with the highest "
                        "world-model estimate (chosen without the true reward)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="output JSON (default: in the run folder)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)

    from torchrl_mlirl.checkpoint import atomic_write_json
    from torchrl_mlirl.envs import make_real_env
    from torchrl_mlirl.evaluation import evaluate_policy, load_actor
    from torchrl_mlirl.metrics import percent_of
    from torchrl_mlirl.tasks import get_task

    try:
        actor, cfg = load_actor(a.run, task=a.task, which=a.which)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(str(e)) from None
    spec = get_task(cfg["task"])
    seed = a.seed if a.seed is not None else 10_000_000 + int(cfg.get("seed", 0))
    env = make_real_env(spec.name, seed=seed)
    res = evaluate_policy(env, actor, a.episodes, deterministic=not a.stochastic)
    env.close()
    run_dir = Path(a.run) if Path(a.run).is_dir() else Path(a.run).parent
    summary = run_dir / "summary.json"
    demo = json.loads(summary.read_text()).get("demonstrator_return") if summary.exists() else None
    sem = float(np.std(res.returns, ddof=1) / np.sqrt(len(res.returns))) if len(res.returns) > 1 else None
    out = {"run": str(run_dir), "task": spec.name, "policy": a.which, "seed": seed, "deterministic": not a.stochastic,
           **res.as_dict(), "return_sem": sem, "returns": res.returns, "lengths": res.lengths,
           "demonstrator_return": demo,
           "percent_of_demonstrator": percent_of(res.mean, demo) if demo is not None else None,
           "d4rl_normalized": spec.d4rl_normalized(res.mean)}
    tag = "" if a.which == "final" else f"_{a.which}"
    path = Path(a.out) if a.out else run_dir / f"eval{tag}_{a.episodes}ep_s{seed}.json"
    atomic_write_json(out, path)
    pct = "" if out["percent_of_demonstrator"] is None else f" = {out['percent_of_demonstrator']:.1f}% of {demo:.1f}"
    print(f"{spec.name}: {res.mean:.1f} ± {sem if sem is not None else float('nan'):.1f} (s.e.m., {a.episodes} "
          f"episodes, min {min(res.returns):.1f}, max {max(res.returns):.1f}){pct}; written to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
