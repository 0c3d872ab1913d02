#!/usr/bin/env python
"""Run a grid of task × dataset type × method × number of demos × seed, one independent resumable run per cell.

Each cell runs ``scripts/train_mlirl.py`` in its own process (``--threads 1``), in ``<runs-dir>/<cell>`` (a killed
cell resumes from its checkpoint there), and writes ``<results-dir>/<cell>.json`` when it finishes; a rerun skips
finished cells (and refuses to, naming each with the field and both values, if a finished cell's result records
other settings than the cell would run with now: per-task config file, defaults and ``--*set``). At the end
``RESULTS.md`` and the bar charts are regenerated from the JSON files.

    python scripts/benchmark.py --tasks hopper halfcheetah walker2d --datasets medium-expert \
        --methods mlirl bc oracle --demos 5 --seeds 0 1 --experts ../shared/experts --workers 2

Methods: ``mlirl``, ``clare``, ``oracle`` (true reward: an upper reference), ``bc`` (demos only), ``iqlearn`` and
``valuedice`` (demos + dataset), ``valuedice_demos`` (ValueDICE on the demos only, as the paper runs it) and
``transfer`` (the model-based SAC on the frozen r_θ of the ``mlirl`` cell of dataset
``--transfer-from`` with the same task, demos and seed; transfer cells run after all others).

``--check`` runs nothing: it makes the checks a run starts with (a finished cell, or a finished sibling seed of an
asked cell, that ran under other settings is refused, as above) and lists the cells a run would start.

Budgets are gradient steps: ``--budget-steps N`` gives every method N (SAC updates for mlirl/oracle/transfer,
i.e. N / ``sac_updates_per_iter`` iterations; actor steps for the model-free methods). Per method, ``--set``
(``MLIRLConfig`` fields), ``--bc-set`` (``BCConfig``) and ``--il-set`` (``OfflineILConfig``) override; without
them the per-cell config files and the dataclass defaults apply.

Backends: ``local`` (default; ``--workers`` processes at a time, default the core count) or ``ray``: each cell is a
Ray task (``num_cpus=1``) on the cluster at ``--address`` (default: a local Ray instance), e.g.
``--backend ray --address auto`` on a cluster's head node. Ray workers run the same command, so they need this
repository at the same path (installed there) and the datasets, runs and results folders on a shared filesystem;
a cell's summary is also returned to the driver, which writes it if the worker's copy is not visible. Ray is an
optional extra: ``pip install -e ".[ray]"``.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from torchrl_mlirl.config import (
    METHODS,
    MODEL_BASED_METHODS,
    MODEL_FREE_METHODS,
    load_config,
    parse_overrides,
    run_config,
)
from torchrl_mlirl.results import DEFAULT_ALSO, write_results
from torchrl_mlirl.run import run_name

ROOT = Path(__file__).resolve().parents[1]


def cell_command(a, task, dataset, method, demos, seed) -> list[str]:
    name = run_name(task, dataset, method, demos, seed)
    cmd = [sys.executable, str(ROOT / "scripts" / "train_mlirl.py"), "--task", task, "--dataset-type", dataset,
           "--method", method, "--num-demos", str(demos), "--seed", str(seed), "--threads", "1",
           "--workdir", str(Path(a.runs_dir).resolve() / name), "--results-dir", str(Path(a.results_dir).resolve())]
    if a.experts:
        cmd += ["--experts", a.experts]
    if a.demos_file:
        cmd += ["--demos", a.demos_file]
    if a.dataset_root and method != "bc":
        cmd += ["--dataset", str(Path(a.dataset_root).resolve() / task / dataset)]
    if method == "transfer":
        source = run_name(task, a.transfer_from, "mlirl", demos, seed)
        cmd += ["--reward-from", str(Path(a.runs_dir).resolve() / source)]
    extra = cell_overrides(a, method, task, dataset)
    if extra:
        cmd += ["--set", *extra]
    return cmd


def cell_overrides(a, method: str, task: str = "hopper", dataset: str = "medium-expert") -> list[str]:
    """The ``key=value`` config overrides a cell of ``method`` runs with (budget first, then the ``--*set`` list)."""
    extra = list({"bc": a.bc_set, "iqlearn": a.il_set, "valuedice": a.il_set,
                  "valuedice_demos": a.il_set}.get(method, a.set))
    if a.budget_steps:
        extra = [*budget_overrides(method, a.budget_steps, a.set, task, dataset), *extra]
    return extra


def stale_cells(a, cells) -> list[str]:
    """Finished cells whose result was produced under other settings than the cell would run with now, one line
    each: the whole config (the per-task config file, the method's defaults, the ``--*set`` lists) against the one
    the result records, fields the result does not record (older summaries), ``NOT_RESULT_FIELDS`` and the fields
    the method does not read (``config.UNREAD_FIELDS``) aside.
    A transfer cell whose source ML-IRL run is gone is checked on its ``--set`` values only."""
    from torchrl_mlirl.checkpoint import NOT_RESULT_FIELDS, config_diff
    from torchrl_mlirl.config import UNREAD_FIELDS, upgrade_config

    out = []
    for cell in cells:
        name, _, result = cell_files(a, cell)
        if not result.exists():
            continue
        ran = upgrade_config(json.loads(result.read_text()).get("config")) or {}  # under today's field names
        now = cell_config(a, *cell)
        now = now if isinstance(now, dict) else dataclasses.asdict(now)
        aside = NOT_RESULT_FIELDS | UNREAD_FIELDS.get(cell[2], frozenset())  # e.g. the oracle reads no r_θ field
        diff = config_diff({k: ran[k] for k in now if k in ran}, now, aside, now="asked")
        if diff:
            out.append(f"{name} ({'; '.join(diff)})")
    return out


def finished_siblings(a, cells) -> list[tuple]:
    """The finished cells of ``a.results_dir`` that differ from an asked cell only in the seed and are not asked
    for: a seed run alone must train under the setting its sibling seeds ran with (``stale_cells`` checks them),
    so that the seeds of one results folder never mix two settings without anyone noticing."""
    asked = set(cells)
    out = []
    for task, dataset, method, demos in dict.fromkeys(c[:4] for c in cells):
        prefix = run_name(task, dataset, method, demos, 0)[:-1]
        for path in sorted(Path(a.results_dir).glob(f"{prefix}*.json")):
            seed = path.stem[len(prefix):]
            cell = (task, dataset, method, demos, int(seed)) if seed.isdigit() else None
            if cell is not None and cell not in asked:
                out.append(cell)
    return out


def cell_config(a, task, dataset, method, demos, seed):
    """The config the cell's run trains under (:func:`torchrl_mlirl.config.run_config`); for a transfer cell whose
    source run is gone, only its ``--set`` values."""
    overrides = parse_overrides(cell_overrides(a, method, task, dataset))
    reward_from = Path(a.runs_dir).resolve() / run_name(task, a.transfer_from, "mlirl", demos, seed)
    try:
        return run_config(method, task, dataset, seed, overrides, reward_from=reward_from)
    except ValueError:
        if method != "transfer" or reward_from.exists():
            raise
        return overrides


def budget_overrides(method: str, steps: int, mlirl_set: list[str], task: str = "hopper",
                     dataset: str = "medium-expert") -> list[str]:
    """The same number of gradient steps for every method: policy (SAC) updates for the model-based ones
    (iterations × ``sac_updates_per_iter`` of the cell's config under ``mlirl_set``), actor steps for BC, IQ-Learn
    and ValueDICE."""
    if method in MODEL_FREE_METHODS:
        return [f"num_steps={steps}"]
    overrides = {k: v for k, v in parse_overrides(mlirl_set).items() if k == "sac_updates_per_iter"}
    per_iter = load_config(task, dataset, overrides).sac_updates_per_iter
    if steps % per_iter:
        raise SystemExit(f"--budget-steps {steps} is not a multiple of sac_updates_per_iter={per_iter}")
    return [f"num_iters={steps // per_iter}"]


def _die_with_parent() -> None:
    """A cell stops when the process that started it dies (harness or Ray worker killed); it resumes next time."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the cell runs to its end


def execute(cmd: list[str], log: str, result: str) -> tuple[int, str | None]:
    """Run one cell's command, appending to its log; return the exit code and the result file's text."""
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, preexec_fn=_die_with_parent,
                            env={**os.environ, "OMP_NUM_THREADS": "1"}).returncode
    return rc, Path(result).read_text() if rc == 0 and Path(result).exists() else None


def cell_files(a, cell) -> tuple[str, Path, Path]:
    name = run_name(*cell)
    return name, Path(a.runs_dir).resolve() / name / "log.txt", Path(a.results_dir).resolve() / f"{name}.json"


def run_local(a, cells) -> list[tuple[str, int]]:
    def one(cell):
        name, log, result = cell_files(a, cell)
        return name, execute(cell_command(a, *cell), str(log), str(result))[0]

    with ThreadPoolExecutor(max_workers=a.workers) as pool:
        return list(pool.map(one, cells))


def run_ray(a, cells) -> list[tuple[str, int]]:
    try:
        import ray
    except ImportError:
        raise SystemExit('--backend ray needs Ray: pip install -e ".[ray]"') from None
    # workers import this script's module (the task function lives here): same path on every node
    path = os.pathsep.join(x for x in (str(ROOT / "scripts"), os.environ.get("PYTHONPATH")) if x)
    ray.init(address=a.address, ignore_reinit_error=True, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": path}})
    task = ray.remote(num_cpus=1, max_retries=0)(execute)
    pending = {}
    for cell in cells:
        name, log, result = cell_files(a, cell)
        pending[task.remote(cell_command(a, *cell), str(log), str(result))] = (name, result)
    out = []
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        name, result = pending.pop(done[0])
        try:
            rc, text = ray.get(done[0])
        except ray.exceptions.RayError as e:  # the worker died or the task could not run: a failed cell
            print(f"{name}: Ray task failed: {e}", flush=True)
            rc, text = -1, None
        if text is not None and not result.exists():  # the worker's disk is not shared with the driver
            result.parent.mkdir(parents=True, exist_ok=True)
            result.write_text(text)
        out.append((name, rc))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["hopper", "halfcheetah", "walker2d"])
    p.add_argument("--datasets", nargs="+", default=["medium-expert"])
    p.add_argument("--methods", nargs="+", default=["mlirl", "bc", "oracle"], choices=list(METHODS))
    p.add_argument("--transfer-from", default="medium-expert",
                   help="dataset type of the ML-IRL cell whose reward a transfer cell uses")
    p.add_argument("--demos", nargs="+", type=int, default=[5])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--experts", default=None, help="expert actors (demos are rolled out per seed)")
    p.add_argument("--demos-file", default=None, help="a saved ExpertDemos file instead of --experts")
    p.add_argument("--dataset-root", default=None, help="dataset cache root (default: the builder's)")
    p.add_argument("--backend", default="local", choices=["local", "ray"])
    p.add_argument("--address", default=None, help="Ray cluster address (ray backend; default: a local instance)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel cells (local backend)")
    p.add_argument("--runs-dir", default="runs/benchmark")
    p.add_argument("--results-dir", default="benchmarks/results")
    p.add_argument("--results-md", default="benchmarks/RESULTS.md")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="MLIRLConfig overrides (mlirl, oracle, transfer)")
    p.add_argument("--bc-set", nargs="*", default=[], metavar="KEY=VALUE", help="BCConfig overrides (bc)")
    p.add_argument("--il-set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="OfflineILConfig overrides (iqlearn, valuedice, valuedice_demos)")
    p.add_argument("--check", action="store_true",
                   help="only make the checks a run starts with (finished cells and their sibling seeds against the "
                        "asked settings) and list the cells it would start; runs and writes nothing")
    p.add_argument("--budget-steps", type=int, default=None,
                   help="gradient steps of every method (SAC updates for mlirl/oracle/transfer, actor steps for the "
                        "others); the --set lists may still override")
    a = p.parse_args(argv)
    if not (a.experts or a.demos_file):
        p.error("give --experts or --demos-file")
    if a.set and not set(MODEL_BASED_METHODS) & set(a.methods):  # it would be dropped without a word
        p.error(f"--set overrides MLIRLConfig ({', '.join(MODEL_BASED_METHODS)}), none of which is in --methods "
                f"{' '.join(a.methods)}: BC takes --bc-set, IQ-Learn and ValueDICE --il-set")
    cells = list(itertools.product(a.tasks, a.datasets, a.methods, a.demos, a.seeds))
    stale = stale_cells(a, cells)
    if stale:
        raise SystemExit("finished cells ran with other settings than asked:\n  " + "\n  ".join(stale) + "\nuse "
                         "another --results-dir and --runs-dir, or delete a cell's JSON to rerun it (a longer run "
                         "resumes from its checkpoint; other changes are refused there)")
    stale = stale_cells(a, finished_siblings(a, cells))
    if stale:
        raise SystemExit("other seeds of these cells, finished in " + a.results_dir + ", ran with other settings "
                         "than the asked seeds would:\n  " + "\n  ".join(stale) + "\nthe seeds of one results "
                         "folder share one setting: pin the old values with --set (an ablation group's 'set'), or "
                         "use another --results-dir and --runs-dir")
    todo = [c for c in cells if not cell_files(a, c)[2].exists()]  # finished cells are skipped
    if a.check:
        print(f"{len(cells)} cells, {len(cells) - len(todo)} finished under the asked settings; to run: "
              + (", ".join(cell_files(a, c)[0] for c in todo) or "none"), flush=True)
        return 0
    # transfer cells need their source ML-IRL run's reward: a second wave, after everything else
    waves = [[c for c in todo if c[2] != "transfer"], [c for c in todo if c[2] == "transfer"]]
    print(f"{len(cells)} cells, {len(cells) - len(todo)} finished earlier, backend {a.backend}", flush=True)
    failed = []
    for wave in waves:
        if not wave:
            continue
        for name, rc in (run_ray if a.backend == "ray" else run_local)(a, wave):
            log = Path(a.runs_dir) / name / "log.txt"
            print(f"{name}: " + ("ok" if rc == 0 else f"exit {rc} (see {log})"), flush=True)
            if rc:
                failed.append(name)
    cmd = "python scripts/aggregate_results.py" + ("" if a.results_dir == "benchmarks/results"
                                                   else f" --results {a.results_dir}")
    also = DEFAULT_ALSO if a.results_dir == "benchmarks/results" else ()  # as aggregate_results.py's default
    rows, _ = write_results(a.results_dir, a.results_md, cmd, also=also)
    print(f"{len(rows)} cells -> {a.results_md}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
