#!/usr/bin/env python
"""Data for a task without an expert actor, from a demonstrator that needs no neural network: a linear controller.

Writes a D4RL-style dataset (noisy-demonstrator episodes at several noise levels plus uniform-random ones; the
true reward is stored for scoring only) and a folder of noiseless demonstrations, both in the local TED format
every loader reads, then prints the ``train_mlirl.py`` command that learns from them:

    python scripts/build_control_data.py --env-id InvertedDoublePendulum-v5 --out data/idp
    python scripts/train_mlirl.py --env-id InvertedDoublePendulum-v5 --dataset data/idp/dataset \\
        --demos data/idp/demos --num-demos 5

``--controller`` (``torchrl_mlirl.data.controllers``): ``lqr`` (default) linearises the MuJoCo simulation about
its upright state and solves the LQR problem; ``search`` is the quick start's random search for a linear gain;
``ars`` is augmented random search (a linear policy on normalised observations, trained on the env's reward for
``--ars-iterations``; for locomotion, e.g. ``--env-id Swimmer-v5``), whose policy is saved as
``demonstrator.npz`` next to the data. Finished folders are kept: rerun with ``--overwrite`` to rebuild.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch


def parse_noise(items: list[str]) -> tuple[tuple[float, int], ...]:
    out = []
    for item in items:
        try:
            noise, size = item.split(":")
            out.append((float(noise), int(size)))
        except ValueError:
            raise SystemExit(f"--noise expects NOISE:SIZE (e.g. 0.1:20000), got {item!r}") from None
    return tuple(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-id", required=True, help="a Gymnasium id, e.g. InvertedDoublePendulum-v5")
    p.add_argument("--controller", default="lqr", choices=["lqr", "search", "ars"])
    p.add_argument("--ars-iterations", type=int, default=60, help="iterations of augmented random search "
                                                                  "(--controller ars)")
    p.add_argument("--out", required=True, help="folder for dataset/, demos/ and build.json")
    p.add_argument("--noise", nargs="+", default=["0.1:20000", "0.2:15000", "0.5:10000"], metavar="NOISE:SIZE",
                   help="Gaussian action-noise levels of the demonstrator and the transitions of each")
    p.add_argument("--random-size", type=int, default=5000, help="transitions of a uniform-random policy")
    p.add_argument("--demos", type=int, default=7, help="noiseless demonstrator episodes (learn from the first "
                                                        "--num-demos, the rest are held out for the reward metric)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true")
    a = p.parse_args(argv)

    from torchrl_mlirl.checkpoint import atomic_write_json
    from torchrl_mlirl.data.build import (
        collect_episode,
        concat_datasets,
        controller_dataset,
        dataset_exists,
        write_dataset,
    )
    from torchrl_mlirl.data.controllers import augmented_random_search, find_linear_controller, lqr_controller
    from torchrl_mlirl.data.demos import DEMO_SEED_LIMIT
    from torchrl_mlirl.tasks import get_task

    try:
        spec = get_task(a.env_id)
    except ValueError as e:
        raise SystemExit(f"--env-id: {e}") from None
    out = Path(a.out)
    data_dir, demos_dir = out / "dataset", out / "demos"
    if (dataset_exists(data_dir) or dataset_exists(demos_dir)) and not a.overwrite:
        print(f"{out} already holds a build (use --overwrite to rebuild)")
    else:
        t0 = time.perf_counter()
        extra = {}
        if a.controller == "lqr":
            try:
                act = lqr_controller(spec.env_id)
            except ValueError as e:
                raise SystemExit(f"--controller lqr: {e}") from None
        elif a.controller == "ars":
            act, curve = augmented_random_search(spec.env_id, a.ars_iterations, seed=a.seed)
            out.mkdir(parents=True, exist_ok=True)
            np.savez(out / "demonstrator.npz", M=act.M, mean=act.mean, std=act.std)
            extra = {"ars_iterations": a.ars_iterations, "ars_curve": [round(r, 2) for r in curve]}
        else:
            K = find_linear_controller(spec.env_id, a.seed)
            def act(obs):
                return K @ obs
        noise = parse_noise(a.noise)
        data = controller_dataset(spec.name, act, noise, a.random_size, seed=a.seed)
        # the demos: noiseless episodes from the demo seeds (seed·1000 + i, disjoint from the dataset's)
        demo_seeds = [a.seed * 1000 + i for i in range(a.demos)]
        if max(demo_seeds) >= DEMO_SEED_LIMIT:
            raise SystemExit(f"--seed {a.seed} puts demo seeds above {DEMO_SEED_LIMIT}; use a smaller one")
        demos = concat_datasets([collect_episode(spec.env_id, lambda obs: np.clip(act(obs), -1, 1), s)
                                 for s in demo_seeds])
        info = {"task": spec.name, "env_id": spec.env_id, "controller": a.controller, "seed": a.seed,
                "noise_sizes": noise, "random_size": a.random_size}
        write_dataset(data, data_dir, {**info, "kind": "dataset"})
        write_dataset(demos, demos_dir, {**info, "kind": "demos", "seeds": demo_seeds})
        ep_returns = torch.zeros(a.demos).index_add_(0, demos["episode"], demos["next", "reward"].reshape(-1))
        report = {**info, "transitions": data.shape[0], "episodes": int(data["episode"].unique().numel()),
                  "terminal_rows": int(data["next", "terminated"].sum()),
                  "dataset_mean_reward": float(data["next", "reward"].mean()),
                  "demo_returns": ep_returns.tolist(), "demo_lengths": torch.bincount(demos["episode"]).tolist(),
                  **extra, "wall_clock_s": time.perf_counter() - t0}
        atomic_write_json(report, out / "build.json")
        print(json.dumps({k: v for k, v in report.items() if k != "noise_sizes"}))
    cmd = ["python", "scripts/train_mlirl.py", "--env-id", spec.env_id, "--dataset", str(data_dir), "--demos",
           str(demos_dir), "--num-demos", str(min(5, a.demos))]
    print("train with:\n    " + shlex.join(cmd))
    return 0


if __name__ == "__main__":
    sys.exit(main())
