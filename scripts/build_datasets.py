#!/usr/bin/env python
"""Build D4RL-style datasets (random, expert, medium-replay, medium, medium-expert) for MuJoCo v5 tasks.

Resumable: finished datasets are skipped, the SAC run resumes from its checkpoint. Data go to the cache dir
(``$TORCHRL_MLIRL_DATA`` or ``~/.cache/torchrl_mlirl/datasets``); manifests are copied to
``benchmarks/datasets/<task>.json``.

    python scripts/build_datasets.py --tasks hopper --experts ../shared/experts

A build that trains SAC leaves its medium actor beside the manifest (``benchmarks/datasets/<task>_medium_policy.pt``,
~300 KB); on a fresh machine the ``medium`` and ``medium-expert`` data are then rebuilt in minutes without SAC:

    python scripts/build_datasets.py --tasks hopper --experts ../shared/experts --medium-policy benchmarks/datasets \
        --stages medium-expert
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from torchrl_mlirl.checkpoint import atomic_write_text
from torchrl_mlirl.data import default_cache_dir
from torchrl_mlirl.dataset_builder import (
    DATASET_TYPES,
    BuildConfig,
    build_task,
    datasets_table,
    manifest_differences,
)
from torchrl_mlirl.trainers.sac import OnlineSACConfig


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["hopper", "halfcheetah", "walker2d"])
    p.add_argument("--experts", default=None, help="folder holding <task>_*.npz expert actors (or one .npz)")
    p.add_argument("--table-only", action="store_true", help="only regenerate <manifest-dir>/DATASETS.md")
    p.add_argument("--cache-dir", default=None, help=f"dataset root (default {default_cache_dir()})")
    p.add_argument("--manifest-dir", default="benchmarks/datasets", help="where to copy manifests ('' to skip)")
    p.add_argument("--reference-dir", default="benchmarks/datasets",
                   help="compare each build with the <task>.json found here before the build (the committed "
                        "manifests) and print how it differs ('' to skip)")
    p.add_argument("--stages", nargs="+", default=list(DATASET_TYPES), choices=DATASET_TYPES)
    p.add_argument("--expert-size", type=int, default=200_000)
    p.add_argument("--medium-size", type=int, default=200_000)
    p.add_argument("--random-size", type=int, default=200_000)
    p.add_argument("--target-fraction", type=float, default=1 / 3)
    p.add_argument("--sac-frames", type=int, default=1_000_000, help="upper bound of the SAC run's env steps")
    p.add_argument("--sac-utd", type=float, default=1.0,
                   help="SAC gradient updates per env step (D4RL's rlkit SAC: 1). Below 1 the run needs more env "
                        "steps to reach the medium target, so medium-replay, its replay buffer, grows: hopper's "
                        "buffer is 66k transitions at 1 against D4RL's ~402k; build such a variant under its own "
                        "--cache-dir and --manifest-dir")
    p.add_argument("--sac-eval-every", type=int, default=5_000)
    p.add_argument("--sac-eval-episodes", type=int, default=10)
    p.add_argument("--sac-eval-every-near-target", type=int, default=1_000)
    p.add_argument("--sac-confirm-episodes", type=int, default=50,
                   help="episodes that confirm an evaluation near the target before SAC stops")
    p.add_argument("--target-tolerance", type=float, default=0.15,
                   help="SAC stops within this fraction of the target (confirmed)")
    p.add_argument("--medium-policy", default=None,
                   help="roll out this medium actor (a <task>_medium_policy.pt, or the folder holding them, e.g. "
                        "benchmarks/datasets) instead of training SAC; skips medium-replay")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    a = p.parse_args(argv)
    if not a.sac_utd > 0:
        p.error(f"--sac-utd must be > 0 (got {a.sac_utd}): SAC without updates never reaches the medium target")
    committed = Path(p.get_default("manifest_dir")).resolve()
    if a.sac_utd != 1.0 and a.manifest_dir and Path(a.manifest_dir).resolve() == committed:
        p.error("--sac-utd other than 1 builds a variant: give it its own --manifest-dir (and --cache-dir), so that "
                "the committed manifests and medium policies in benchmarks/datasets stay as they are")
    if not a.table_only and not a.experts:
        p.error("--experts is required to build")
    return a


def build_config(a: argparse.Namespace) -> BuildConfig:
    """The ``BuildConfig`` that the parsed command line asks for."""
    sac = OnlineSACConfig(eval_every=a.sac_eval_every, eval_episodes=a.sac_eval_episodes,
                          eval_every_near_target=a.sac_eval_every_near_target, num_threads=a.threads,
                          confirm_episodes=a.sac_confirm_episodes, target_tolerance=a.target_tolerance,
                          utd=a.sac_utd)
    return BuildConfig(expert_size=a.expert_size, medium_size=a.medium_size, random_size=a.random_size,
                       target_fraction=a.target_fraction, sac_total_frames=a.sac_frames, sac=sac, seed=a.seed,
                       stages=tuple(a.stages), medium_policy=a.medium_policy)


def main(argv=None) -> int:
    a = parse_args(argv)
    if a.table_only:
        atomic_write_text(datasets_table(a.manifest_dir), Path(a.manifest_dir) / "DATASETS.md")
        return 0
    if a.threads:
        torch.set_num_threads(a.threads)
    cfg = build_config(a)
    for task in a.tasks:
        ref_file = Path(a.reference_dir) / f"{task}.json" if a.reference_dir else None
        reference = json.loads(ref_file.read_text()) if ref_file is not None and ref_file.is_file() else None
        m = build_task(task, a.experts, a.cache_dir, cfg, manifest_dir=a.manifest_dir or None)
        sizes = {k: v["size"] for k, v in m["datasets"].items()}
        print(f"{task}: {sizes}; medium policy: {m.get('medium_policy', {}).get('return_stochastic')}", flush=True)
        if reference is not None:
            diffs = manifest_differences(m, reference)
            print(f"{task}: " + (f"differs from {ref_file}: " + "; ".join(diffs) + " (runs on these data train a "
                                 "new world model; their results do not share earlier runs' fit)" if diffs
                                 else f"matches {ref_file}"), flush=True)
        if a.manifest_dir:
            atomic_write_text(datasets_table(a.manifest_dir), Path(a.manifest_dir) / "DATASETS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
