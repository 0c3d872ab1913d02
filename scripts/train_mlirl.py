#!/usr/bin/env python
"""Offline ML-IRL (or a baseline): fit (or reuse) the world model, learn the reward and the policy, score in the
real env.

With no arguments it runs the offline quick start (InvertedPendulum-v5, data and demonstrator built here, ~15
minutes on 2 cores). On benchmark data:

    python scripts/train_mlirl.py --task hopper --dataset-type medium-expert \\
        --experts ../shared/experts --num-demos 5 --seed 0

``--dataset`` takes a local dataset folder (default: the builder's cache), ``d4rl:<id>`` or ``minari:<id>``.
Per-cell settings come from ``torchrl_mlirl/configs/<task>-<dataset-type>.json``; ``--set key=value`` overrides
any field of ``MLIRLConfig``. A killed run resumes from its checkpoint when started again with the same
``--workdir`` and settings; only the run length (``num_iters``, ``num_steps``) and the evaluation, logging and
checkpoint cadence may change (e.g. ``--set num_iters=300`` continues a finished 100-iteration run); other
changes are refused. The world model is fitted once per dataset and cached next to it.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import torch

from torchrl_mlirl.config import METHODS, MODEL_FREE_METHODS, parse_overrides, run_config


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    task = p.add_mutually_exclusive_group()
    task.add_argument("--task", default=None,
                      help="hopper | halfcheetah | walker2d | inverted_pendulum, or any name or id get_task "
                           "knows (none: the quick start)")
    task.add_argument("--env-id", default=None,
                      help="a Gymnasium id (e.g. Ant-v5) for a task without an entry: its spec is derived "
                           "from the env, and its name (ant_v5) names the config, dataset and result files")
    p.add_argument("--dataset-type", default="medium-expert", help="medium | medium-replay | medium-expert")
    p.add_argument("--dataset", default=None, help="local dataset dir, d4rl:<id> or minari:<id> "
                                                   "(default: <cache>/<task>/<dataset-type>)")
    p.add_argument("--dataset-root", default=None, help="torchrl cache root for d4rl:/minari: datasets")
    p.add_argument("--demos", default=None,
                   help="a saved ExpertDemos .pt file, or a dataset split at its episode ends: a local "
                        "dataset dir, a D4RL .hdf5 file, d4rl:<id> or minari:<id> (with --dataset-root) "
                        "(default: roll out --experts)")
    p.add_argument("--experts", default=None, help="folder with <task>_*.npz expert actors")
    p.add_argument("--num-demos", type=int, default=5,
                   help="demos to learn from: the first N complete episodes (ending terminated or truncated, "
                        "of any length)")
    p.add_argument("--heldout-demos", type=int, default=2, help="extra expert episodes for the reward metric")
    p.add_argument("--method", default="mlirl", choices=list(METHODS),
                   help="clare: CLARE (Yue et al. 2023), the same world model and SAC with CLARE's reward step; "
                        "oracle: the same model-based SAC on the TRUE reward (an upper reference, not IRL); "
                        "bc: behaviour cloning on the demos (--set takes BCConfig fields); iqlearn, valuedice: the "
                        "offline imitation baselines on demos + dataset (--set takes OfflineILConfig fields); "
                        "valuedice_demos: ValueDICE on the demos alone, as the paper runs it; transfer: the same "
                        "model-based SAC on a frozen r_θ from --reward-from (reward transfer)")
    p.add_argument("--reward-from", default=None,
                   help="for --method transfer: an ML-IRL run folder (or its checkpoint.pt) whose r_θ labels the data")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", default=None, help="a JSON config file instead of the cell's")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override MLIRLConfig fields")
    p.add_argument("--workdir", default=None,
                   help="run folder (default runs/<task>-<dataset-type>-<method>-d<N>-s<seed>)")
    p.add_argument("--results-dir", default=None, help="also copy summary.json and curve.png there, named by cell")
    p.add_argument("--no-resume", action="store_true", help="start over even if a checkpoint exists")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--fit-only", action="store_true",
                   help="fit (or find) the cell's world model and stop; e.g. once on all cores before seeds that "
                        "share it (model_seed) run one per core")
    return p


def quickstart(a, overrides: dict) -> int:
    from torchrl_mlirl.quickstart import run_quickstart

    out = run_quickstart(a.workdir or "runs/quickstart", seed=a.seed, overrides=overrides)
    print("\n=== quick start: InvertedPendulum-v5, real-env returns (deterministic, 10 episodes) ===")
    print(f"learned policy (ML-IRL): {out['learned_return']:8.1f}")
    print(f"demonstrator           : {out['demonstrator_return']:8.1f}")
    print(f"random policy          : {out['random_return']:8.1f}")
    print("reward Pearson (held-out expert): "
          + ("undefined: the task's true reward is a constant 1 per step" if out["reward_pearson"] is None
             else f"{out['reward_pearson']:.3f}"))
    print(f"wall-clock {out['wall_clock_s']:.0f} s; results in {out['workdir']}")
    return 0


def load_demos(a):
    """``--demos`` / ``--experts`` → ``(demos, held-out transitions)`` (:func:`torchrl_mlirl.run.load_run_demos`)."""
    from torchrl_mlirl.run import load_run_demos

    if not (a.demos or a.experts):
        raise SystemExit("give --experts (expert actors to roll out) or --demos (saved demos or a dataset)")
    try:
        return load_run_demos(a.task, a.num_demos, a.heldout_demos, a.seed, demos=a.demos, experts=a.experts,
                              root=a.dataset_root)
    except ValueError as e:  # the library names its arguments (num_demos, demos: …); the flags are --num-demos, …
        msg = str(e)
        arg = next((k for k in ("num_demos", "heldout_demos", "demos") if msg.startswith(k)), None)
        raise SystemExit(msg if arg is None else "--" + arg.replace("_", "-") + msg[len(arg):]) from None


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    try:
        overrides = parse_overrides(a.set)
    except ValueError as e:
        raise SystemExit(f"--set: {e}") from None
    if a.task is None and a.env_id is None:
        return quickstart(a, overrides)
    from torchrl_mlirl.checkpoint import record_commit, seed_everything
    from torchrl_mlirl.modules.termination import termination_name
    from torchrl_mlirl.run import finish_run, prepare_world_model, run_name, train
    from torchrl_mlirl.tasks import get_task

    try:  # the task's name, as get_task and every file name take it
        a.task = get_task(a.env_id or a.task).name
    except ValueError as e:
        raise SystemExit(f"--{'env-id' if a.env_id else 'task'}: {e}") from None
    try:
        cfg = run_config(a.method, a.task, a.dataset_type, a.seed, overrides, path=a.config, reward_from=a.reward_from)
    except ValueError as e:
        raise SystemExit(f"--{'reward-from' if 'reward_from' in str(e) else 'set'}: {e}") from None
    if a.method not in MODEL_FREE_METHODS:  # an unknown termination fails before any data is read
        try:
            termination_name(cfg.termination, cfg.task)
        except ValueError as e:
            raise SystemExit(f"--set termination: {e}") from None
    seed_everything(cfg.seed)  # before the world model's ensemble (and anything else) is built
    if a.fit_only:
        if a.method in MODEL_FREE_METHODS:
            raise SystemExit(f"--fit-only: --method {a.method} uses no world model")
        prepare_world_model(cfg, a.dataset, a.dataset_root)
        print("world model ready", flush=True)
        return 0
    demos, eval_expert = load_demos(a)
    print(f"demos: {demos.num_trajectories} trajectories, lengths {demos.lengths.tolist()}, "
          f"mean return {demos.mean_return:.1f}", flush=True)
    name = run_name(a.task, a.dataset_type, a.method, a.num_demos, a.seed)
    workdir = Path(a.workdir or f"runs/{name}")
    if a.no_resume and workdir.exists():
        shutil.rmtree(workdir)
    record_commit(workdir)
    summary = train(a.method, cfg, demos, workdir, eval_expert=eval_expert, dataset=a.dataset, root=a.dataset_root)
    finish_run(summary, workdir, name, a.results_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
