#!/usr/bin/env python
"""Data for a task without an expert actor, from a demonstrator trained here: one online SAC run.

Trains the demonstrator (resumable; an actor snapshot at every evaluation), then writes D4RL-style ``expert``,
``medium`` (the run's snapshot closest to a third of the expert's return), ``medium-replay``, ``medium-expert``
and a ``demos`` folder of deterministic demonstrator episodes, in the local TED format every loader reads
(``torchrl_mlirl.demonstrator_data``), and prints the ``train_mlirl.py`` command that learns from them:

    python scripts/build_demonstrator_data.py --env-id Swimmer-v5 --out data/swimmer --sac-frames 300000
    # the SAC's own settings: --sac-set gamma=0.999 num_cells=[64,64] (any OnlineSACConfig field)
    python scripts/train_mlirl.py --env-id Swimmer-v5 --dataset data/swimmer/medium-expert \\
        --demos data/swimmer/demos --num-demos 5

A killed build resumes where it stopped (the SAC run from its checkpoint; finished datasets are kept).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-id", required=True, help="Gymnasium id (or a task name)")
    p.add_argument("--out", required=True, help="folder for sac/, the datasets, demos/ and build.json")
    p.add_argument("--sac-frames", type=int, default=300_000, help="environment steps of the demonstrator's SAC")
    p.add_argument("--sac-eval-every", type=int, default=5_000, help="steps between evaluations (and snapshots)")
    p.add_argument("--sac-eval-episodes", type=int, default=10)
    p.add_argument("--expert-size", type=int, default=200_000)
    p.add_argument("--medium-size", type=int, default=200_000)
    p.add_argument("--medium-fraction", type=float, default=1 / 3,
                   help="the medium snapshot's return, as a fraction of the expert data's")
    p.add_argument("--demos", type=int, default=10, help="deterministic demonstrator episodes in demos/")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    p.add_argument("--sac-set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="OnlineSACConfig overrides for the demonstrator's SAC, e.g. gamma=0.999 num_cells=[64,64]")
    a = p.parse_args(argv)

    from torchrl_mlirl.config import config_from, parse_overrides
    from torchrl_mlirl.demonstrator_data import DemonstratorDataConfig, build_demonstrator_data
    from torchrl_mlirl.tasks import get_task
    from torchrl_mlirl.trainers.sac import OnlineSACConfig

    try:
        spec = get_task(a.env_id)
    except ValueError as e:
        raise SystemExit(f"--env-id: {e}") from None
    try:
        sac = config_from(OnlineSACConfig, {"eval_every": a.sac_eval_every, "eval_episodes": a.sac_eval_episodes,
                                            "eval_every_near_target": None, "num_threads": a.threads,
                                            **parse_overrides(a.sac_set)}, "OnlineSACConfig fields")
    except ValueError as e:
        raise SystemExit(f"--sac-set: {e}") from None
    cfg = DemonstratorDataConfig(sac_frames=a.sac_frames, expert_size=a.expert_size, medium_size=a.medium_size,
                                 medium_fraction=a.medium_fraction, num_demos=a.demos, seed=a.seed, sac=sac)
    try:
        report = build_demonstrator_data(spec.env_id, a.out, cfg)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    print(json.dumps({"demonstrator": {k: v for k, v in report["demonstrator"].items() if k != "eval_history"},
                      "medium_policy": report["medium_policy"],
                      "datasets": {k: {f: v[f] for f in ("size", "return_mean")} for k, v in report["datasets"].items()},
                      "demo_returns": report["demos"]["returns"]}, indent=1))
    cmd = ["python", "scripts/train_mlirl.py", "--env-id", spec.env_id, "--dataset", f"{a.out}/medium-expert",
           "--demos", f"{a.out}/demos", "--num-demos", str(min(5, a.demos))]
    print("train with:\n    " + shlex.join(cmd))
    return 0


if __name__ == "__main__":
    sys.exit(main())
