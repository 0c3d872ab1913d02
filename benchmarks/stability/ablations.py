#!/usr/bin/env python
"""Ablations of the stability levers: run them through ``scripts/benchmark.py`` and tabulate their L10 scores.

``ablations.json`` holds groups; each group fixes a cell, its seeds and a reduced budget (``set``), and lists
rows, each one change (``set`` overrides on top of the group's). A row's runs go to
``<runs-dir>/<group>/<row>`` and their summaries to ``results/<group>/<row>/``; finished runs are skipped and a
killed one resumes (the harness's rules). The table (``STABILITY.md``, ``STABILITY.json``) gives per row: the
change, the cell, the seeds, the budget, L10 as % of the demonstrator per seed and their mean, the std of the last
10 evaluations within each run (how much the policy swings), the wall-clock, and the command that reproduces it;
``STABILITY_<group>.png`` shows the rows' learning curves, mean ± std over seeds.

    python benchmarks/stability/ablations.py --fit --groups hopper-mlirl --threads 2   # the shared world model first
    python benchmarks/stability/ablations.py --run --groups hopper-oracle --experts ../shared/experts
    python benchmarks/stability/ablations.py            # the table only, from the result files
    python benchmarks/stability/ablations.py --check    # do the rows' results match their printed commands?

``--check`` guards the table's commands: a per-task config file that adopts a setting changes what a row's command
runs, so a group pins the values its rows ran with (e.g. ``actor_ema=null``) and ``--check`` names every row whose
committed results its command would no longer reproduce (``scripts/benchmark.py --check``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
NO_WORLD_MODEL = ("bc", "iqlearn", "valuedice", "valuedice_demos")
"""Methods whose runs read no world model (nothing for ``--fit`` to fit)."""


def row_args(group: dict, row: dict, name: str, runs_dir: str, experts: str,
             seeds: list[int] | None = None) -> list[str]:
    """The ``scripts/benchmark.py`` arguments of one row (``seeds``: a subset of the group's; default all)."""
    return [*group["cell"], "--seeds", *map(str, group["seeds"] if seeds is None else seeds), "--experts", experts,
            "--runs-dir", f"{runs_dir}/{name}/{row['name']}", "--results-dir", str(result_dir(name, row)),
            "--results-md", f"{runs_dir}/{name}/{row['name']}/RESULTS.md",
            "--set", *group["set"], *row["set"]]


def fit_args(group: dict, row: dict, threads: int) -> list[list[str]]:
    """The ``scripts/train_mlirl.py --fit-only`` arguments that cache the world model(s) a row's runs read: one per
    task, dataset type and kind of ensemble (the oracle's predicts the reward, every other method's does not)."""
    p = argparse.ArgumentParser(add_help=False)
    for flag in ("--tasks", "--datasets", "--methods"):
        p.add_argument(flag, nargs="+", default=[])
    cell, _ = p.parse_known_args(group["cell"])
    kinds = sorted({"oracle" if m == "oracle" else "mlirl" for m in cell.methods if m not in NO_WORLD_MODEL})
    return [["--task", t, "--dataset-type", d, "--method", m, "--fit-only", "--threads", str(threads),
             "--set", *group["set"], *row["set"]] for t in cell.tasks for d in cell.datasets for m in kinds]


def result_dir(name: str, row: dict, root: Path = HERE.relative_to(ROOT) / "results") -> Path:
    """Where a row's summaries go; relative to the repository root (the commands run there)."""
    return root / name / row["name"]


def benchmark_main(argv: list[str]) -> int:
    """``scripts/benchmark.py``'s ``main`` (the harness every row runs through)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmark import main

    return main(argv)


def check(groups: dict, chosen: dict[str, list[dict]], runs_dir: str, experts: str) -> list[str]:
    """The rows (of ``chosen``: group name -> rows) whose committed results ran under other settings than the row's
    command asks today, one ``"group/row: why"`` each (``scripts/benchmark.py --check``'s refusal)."""
    out = []
    for name, rows in chosen.items():
        for row in rows:
            try:
                benchmark_main([*row_args(groups[name], row, name, runs_dir, experts), "--check"])
            except SystemExit as e:
                out.append(f"{name}/{row['name']}: {e}")
    return out


def fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def selected(rec: dict) -> str:
    """The model-selected score per seed with its rank correlation, or '–' for runs that logged no estimate."""
    cells = [f"s{s}: {fmt(v)} ({rec['model_return_spearman'][s]:+.2f})"
             for s, v in sorted(rec["model_selected_percent"].items())
             if v is not None and rec["model_return_spearman"][s] is not None]
    return ", ".join(cells) or "–"


def table(groups: dict, runs_dir: str, experts: str, results: Path | None = None) -> tuple[list[dict], str]:
    """The rows' records and the Markdown table, from the summaries under ``results`` (default ``results/``)."""
    rows, lines = [], ["# Stability ablations", "",
                       ("Generated by `python benchmarks/stability/ablations.py` from `results/`. L10: the mean of "
                        "the evaluations after each of a run's final 10 iterations (10 deterministic real-env "
                        "episodes each), % of the run's demonstrator; 'within-run std': the std of those 10 "
                        "evaluations, % of the demonstrator, mean over seeds; 'model-selected': the one evaluation of the window whose "
                        "world-model estimate (`model_return`, no true reward) is highest, i.e. what a user without "
                        "the env would keep, with the estimate's rank correlation to the real return over the "
                        "run's evaluations (runs from before the estimate existed: '–'). Each row reproduces with its command "
                        "(`ablations.py --run` runs them with `--workers 2`)."), ""]
    for name, group in groups.items():
        lines += [f"## {name}", "", group["about"], "",
                  ("| row | change | seeds | budget (SAC updates) | L10 % per seed | L10 % mean ± std | within-run "
                   "std % | model-selected % per seed (Spearman) | wall-clock per run (s) |"), "|" + "---|" * 9]
        cmds = []
        for row in group["rows"]:
            folder = ROOT / result_dir(name, row) if results is None else result_dir(name, row, results)
            runs = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]
            runs = [r for r in runs if "l10_return" in r]
            per_seed = {r["seed"]: r["l10_percent_of_demonstrator"] for r in runs}
            within = [100 * r["l10_within_std"] / r["demonstrator_return"] for r in runs
                      if r["l10_within_std"] is not None]
            vals = [v for v in per_seed.values() if v is not None]
            mean = sum(vals) / len(vals) if vals else None
            std = (sum((v - mean) ** 2 for v in vals) / len(vals)) ** 0.5 if vals else None
            budget = sorted({r["budget"].get("sac_updates", r["budget"].get("gradient_steps")) for r in runs})
            rec = {"group": name, "row": row["name"], "change": row["change"], "seeds": sorted(per_seed),
                   "budget": budget, "l10_percent": per_seed, "l10_percent_mean": mean, "l10_percent_std": std,
                   "within_run_std_percent": sum(within) / len(within) if within else None,
                   "model_selected_percent": {r["seed"]: r.get("model_selected_percent_of_demonstrator")
                                              for r in runs},
                   "model_return_spearman": {r["seed"]: r.get("model_return_spearman") for r in runs},
                   "wall_clock_s": {r["seed"]: r["wall_clock_s"] for r in runs},
                   "command": "python scripts/benchmark.py " + shlex.join(row_args(group, row, name, runs_dir,
                                                                                    experts))}
            rows.append(rec)
            lines.append(
                f"| {row['name']} | {row['change']} | {', '.join(map(str, rec['seeds'])) or '–'} | "
                f"{'/'.join(f'{b:,}' for b in budget) or '–'} | "
                f"{', '.join(f's{s}: {fmt(v)}' for s, v in sorted(per_seed.items())) or '–'} | "
                f"{fmt(mean)} ± {fmt(std)} | {fmt(rec['within_run_std_percent'])} | "
                f"{selected(rec)} | "
                f"{', '.join(f'{w:.0f}' for _, w in sorted(rec['wall_clock_s'].items())) or '–'} |")
            cmds.append(f"    # {row['name']}\n    {rec['command']}")
        if group.get("findings"):
            lines += ["", "Findings: " + group["findings"]]
        lines += ["", "Commands:", "", *cmds, ""]
    return rows, "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spec", default=str(HERE / "ablations.json"))
    p.add_argument("--groups", nargs="*", default=None, help="groups to run (default: all)")
    p.add_argument("--rows", nargs="*", default=None, help="rows to run (default: all of each group)")
    p.add_argument("--fit", action="store_true",
                   help="first fit the world models the rows read (on --threads threads; cached, resumable)")
    p.add_argument("--threads", type=int, default=2, help="threads of the --fit")
    p.add_argument("--run", action="store_true", help="run the rows' missing runs first (resumable)")
    p.add_argument("--check", action="store_true",
                   help="only check that each row's results are what its command runs today (exit 1 naming the "
                        "rows that are not); writes nothing")
    p.add_argument("--seeds", type=int, nargs="*", default=None,
                   help="with --run: only these of each group's seeds (default: all; others must be the group's)")
    p.add_argument("--workers", type=int, default=2, help="runs at a time within a row")
    p.add_argument("--experts", default="../shared/experts")
    p.add_argument("--runs-dir", default="runs/stability")
    p.add_argument("--out", default=str(HERE / "STABILITY"), help="writes <out>.md and <out>.json")
    a = p.parse_args(argv)
    groups = json.loads(Path(a.spec).read_text())
    chosen = {name: [row for row in group["rows"] if a.rows is None or row["name"] in a.rows]
              for name, group in groups.items() if a.groups is None or name in a.groups}
    if a.check:
        stale = check(groups, chosen, a.runs_dir, a.experts)
        print("\n".join(stale) or "every row's results match its command", flush=True)
        return 1 if stale else 0
    if a.fit:
        for name, rows in chosen.items():
            # rows that leave the world model alone give the same model: the later fits find it cached
            for args in dict.fromkeys(tuple(x) for row in rows for x in fit_args(groups[name], row, a.threads)):
                subprocess.run([sys.executable, str(ROOT / "scripts" / "train_mlirl.py"), *args], cwd=ROOT, check=True)
    if a.run:
        for name, rows in chosen.items():
            group = groups[name]
            if a.seeds is not None and set(a.seeds) - set(group["seeds"]):
                raise SystemExit(f"--seeds {sorted(set(a.seeds) - set(group['seeds']))} are not seeds of group "
                                 f"{name!r}: {group['seeds']}")
            for row in rows:
                benchmark_main([*row_args(group, row, name, a.runs_dir, a.experts, a.seeds),
                                "--workers", str(a.workers)])
    rows, md = table(groups, a.runs_dir, a.experts)
    from torchrl_mlirl.checkpoint import atomic_write_json, atomic_write_text
    from torchrl_mlirl.plotting import plot_seed_bands

    atomic_write_json(rows, f"{a.out}.json")
    atomic_write_text(md, f"{a.out}.md")
    for name, group in groups.items():  # learning curves per row, mean ± std over seeds
        runs = {row["name"]: [json.loads(p.read_text()) for p in sorted((ROOT / result_dir(name, row)).glob("*.json"))]
                for row in group["rows"]}
        if any(runs.values()):
            plot_seed_bands({k: v for k, v in runs.items() if v}, f"{a.out}_{name}.png", f"{name}: ablation rows",
                            window=10)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
