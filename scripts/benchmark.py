#!/usr/bin/env python
"""Run a grid of task × dataset type × method × number of demos × seed, one independent resumable run per cell.

Each cell runs ``scripts/train_mlirl.py`` in its own process (``--threads 1``), in ``<runs-dir>/<cell>`` (a killed
cell resumes from its checkpoint there), and writes ``<results-dir>/<cell>.json`` when it finishes; a rerun skips
finished cells. At the end ``RESULTS.md`` and the bar charts are regenerated from the JSON files.

    python scripts/benchmark.py --tasks hopper halfcheetah walker2d --datasets medium-expert \\
        --methods mlirl bc oracle --demos 5 --seeds 0 1 --experts ../shared/experts --workers 2

Budgets: ``--set`` (ML-IRL/oracle ``MLIRLConfig`` fields) and ``--bc-set`` (``BCConfig`` fields) fix each method's
gradient steps; the defaults are the per-cell config files and ``BCConfig``.
Only the local-process backend exists so far (one run per worker; ``--workers`` defaults to the core count).
"""

from __future__ import annotations

import argparse
import itertools
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cell_name(task, dataset, method, demos, seed) -> str:
    return f"{task}-{dataset}-{method}-d{demos}-s{seed}"


def cell_command(a, task, dataset, method, demos, seed) -> list[str]:
    name = cell_name(task, dataset, method, demos, seed)
    cmd = [sys.executable, str(ROOT / "scripts" / "train_mlirl.py"), "--task", task, "--dataset-type", dataset,
           "--method", method, "--num-demos", str(demos), "--seed", str(seed), "--threads", "1",
           "--workdir", str(Path(a.runs_dir) / name), "--results-dir", a.results_dir]
    if a.experts:
        cmd += ["--experts", a.experts]
    if a.demos_file:
        cmd += ["--demos", a.demos_file]
    if a.dataset_root and method != "bc":
        cmd += ["--dataset", str(Path(a.dataset_root) / task / dataset)]
    extra = a.bc_set if method == "bc" else a.set
    if extra:
        cmd += ["--set", *extra]
    return cmd


def run_cell(a, cell) -> tuple[str, int]:
    name = cell_name(*cell)
    if (Path(a.results_dir) / f"{name}.json").exists():
        return name, 0  # finished earlier
    log = Path(a.runs_dir) / name / "log.txt"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        rc = subprocess.run(cell_command(a, *cell), stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
                            env={**os.environ, "OMP_NUM_THREADS": "1"}).returncode
    return name, rc


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["hopper", "halfcheetah", "walker2d"])
    p.add_argument("--datasets", nargs="+", default=["medium-expert"])
    p.add_argument("--methods", nargs="+", default=["mlirl", "bc", "oracle"], choices=["mlirl", "bc", "oracle"])
    p.add_argument("--demos", nargs="+", type=int, default=[5])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--experts", default=None, help="expert actors (demos are rolled out per seed)")
    p.add_argument("--demos-file", default=None, help="a saved ExpertDemos file instead of --experts")
    p.add_argument("--dataset-root", default=None, help="dataset cache root (default: the builder's)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--runs-dir", default="runs/benchmark")
    p.add_argument("--results-dir", default="benchmarks/results")
    p.add_argument("--results-md", default="benchmarks/RESULTS.md")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="MLIRLConfig overrides (mlirl, oracle)")
    p.add_argument("--bc-set", nargs="*", default=[], metavar="KEY=VALUE", help="BCConfig overrides (bc)")
    a = p.parse_args(argv)
    if not (a.experts or a.demos_file):
        p.error("give --experts or --demos-file")
    cells = list(itertools.product(a.tasks, a.datasets, a.methods, a.demos, a.seeds))
    print(f"{len(cells)} cells, {a.workers} at a time", flush=True)
    failed = []
    with ThreadPoolExecutor(max_workers=a.workers) as pool:
        for name, rc in pool.map(lambda c: run_cell(a, c), cells):
            log = Path(a.runs_dir) / name / "log.txt"
            print(f"{name}: " + ("ok" if rc == 0 else f"exit {rc} (see {log})"), flush=True)
            if rc:
                failed.append(name)
    from aggregate_results import main as aggregate_main

    aggregate_main(["--results", a.results_dir, "--out", a.results_md])
    return 1 if failed else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT / "scripts"))
    sys.exit(main())
