"""Aggregating run summaries (``benchmarks/results/*.json``) into ``RESULTS.md`` and per-task bar charts.

Every number in the table comes from the JSON files: per cell (task × dataset × method × demos), mean ± std over
seeds of the final evaluation (the best one and the mean of the last three stated separately), as % of the
demonstrator's return and D4RL-normalised.

Example:
    >>> from torchrl_mlirl.results import aggregate
    >>> rows = aggregate([{"task": "hopper", "dataset": "medium-expert", "method": "bc", "num_demos": 5, "seed": 0,
    ...                    "final_return": 900.0, "best_return": 1000.0, "demonstrator_return": 3000.0,
    ...                    "percent_of_demonstrator": 30.0, "d4rl_normalized": 28.3}])
    >>> rows[0]["percent_mean"], rows[0]["num_seeds"]
    (30.0, 1)
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

KEY = ("task", "dataset", "method", "num_demos")


def load_summaries(folder: str | Path) -> list[dict]:
    """Every run summary in ``folder`` (files with the summary fields; others, e.g. quickstart.json, skipped).

    A summary ``<cell>.json`` with a ``<cell>.eval.json`` beside it (``scripts/evaluate_policy.py --out``: the final
    policy re-scored on fresh seeds, usually with more episodes) gets its mean return and episode count as
    ``rescored_return`` and ``rescored_episodes``."""
    out = []
    for f in sorted(Path(folder).glob("*.json")):
        d = json.loads(f.read_text())
        if all(k in d for k in (*KEY, "seed", "final_return")):
            rescored = f.with_suffix(".eval.json")
            if rescored.exists():
                e = json.loads(rescored.read_text())
                d["rescored_return"], d["rescored_episodes"] = e["return_mean"], e["num_episodes"]
            out.append(d)
    return out


def _stat(values: list[float | None]) -> tuple[float | None, float | None]:
    v = [x for x in values if x is not None]
    if not v:
        return None, None
    return float(np.mean(v)), float(np.std(v))


def aggregate(summaries: list[dict]) -> list[dict]:
    """One row per cell with mean/std over seeds of final/best return, % of demonstrator and D4RL score."""
    cells: dict[tuple, list[dict]] = defaultdict(list)
    for s in summaries:
        cells[tuple(s[k] for k in KEY)].append(s)
    rows = []
    for key, runs in sorted(cells.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        row = dict(zip(KEY, key))
        row["num_seeds"] = len(runs)
        row["seeds"] = sorted(r["seed"] for r in runs)
        for name, field in (("final", "final_return"), ("best", "best_return"), ("percent", "percent_of_demonstrator"),
                            ("d4rl", "d4rl_normalized"), ("pearson", "reward_pearson")):
            row[f"{name}_mean"], row[f"{name}_std"] = _stat([r.get(field) for r in runs])
        for name, field in (("best_percent_mean", "best_return"), ("last3_percent_mean", "last_k_mean"),
                            ("rescored_percent_mean", "rescored_return")):
            row[name], _ = _stat([100 * r[field] / r["demonstrator_return"] for r in runs if r.get(field) is not None])
        row["rescored_episodes"] = sorted({r["rescored_episodes"] for r in runs if "rescored_episodes" in r})
        row["steps"] = sorted({r.get("sac_updates") or r.get("gradient_steps") or 0 for r in runs})
        # transfer cells: the ML-IRL run(s) whose frozen r_θ labelled the data (the reward file's folder)
        row["reward_from"] = sorted({Path(r["config"]["reward_path"]).parent.name for r in runs
                                     if r.get("config", {}).get("reward_path")})
        rows.append(row)
    return rows


def _fmt(m, s, digits=1) -> str:
    return "–" if m is None else f"{m:.{digits}f} ± {s:.{digits}f}"


def results_markdown(rows: list[dict], command: str) -> str:
    lines = ["# Results", "", "Generated from `benchmarks/results/*.json` by", "", f"    {command}", "",
             "Mean ± std over seeds of the **last** evaluation (deterministic policy, real MuJoCo env); the best "
             "evaluation and the mean of the last three (a steadier figure where returns swing between "
             "evaluations) are given separately. % is of the demonstrator's return (the mean return of the run's "
             "own demos); D4RL-normalised uses D4RL's random/expert references. '% (final policy, re-scored)': "
             "the last checkpoint's policy scored again on fresh seeds (`scripts/evaluate_policy.py`; episodes in "
             "brackets), where that was done. 'gradient steps': SAC updates (ML-IRL, oracle, transfer) or the "
             "baseline's gradient steps, per run.", "",
             "| task | dataset | method | demos | seeds | gradient steps | final return | % of demonstrator (last) | "
             "% (last 3) | % (best) | % (final policy, re-scored) | D4RL-normalised | reward Pearson |",
             "|" + "---|" * 13]
    if not rows:
        lines.append("| (no run summaries yet) |" + " |" * 12)
    for r in rows:
        best, last3, rescored = ("–" if r[k] is None else f"{r[k]:.1f}"
                                 for k in ("best_percent_mean", "last3_percent_mean", "rescored_percent_mean"))
        if r["rescored_episodes"]:
            rescored += f" ({'/'.join(map(str, r['rescored_episodes']))} ep.)"
        lines.append(f"| {r['task']} | {r['dataset']} | {r['method']} | {r['num_demos']} | {r['num_seeds']} "
                     f"({', '.join(map(str, r['seeds']))}) | {'/'.join(f'{k:,}' for k in r['steps'])} | "
                     f"{_fmt(r['final_mean'], r['final_std'])} | "
                     f"{_fmt(r['percent_mean'], r['percent_std'])} | {last3} | {best} | {rescored} | "
                     f"{_fmt(r['d4rl_mean'], r['d4rl_std'])} | {_fmt(r['pearson_mean'], r['pearson_std'], 2)} |")
    sources = [r for r in rows if r["reward_from"]]
    if sources:
        lines += ["", "Reward transfer (paper Fig. 4): model-based SAC with the penalty on the dataset of the row, its "
                  "reward the frozen r_θ of an ML-IRL run on another dataset; the true reward is not used, and the "
                  "reward Pearson is that r_θ's on held-out expert transitions.", ""]
        lines += [f"- {r['task']} {r['dataset']} transfer: r_θ of `{'`, `'.join(r['reward_from'])}`" for r in sources]
    return "\n".join(lines) + "\n"


def bar_charts(rows: list[dict], folder: str | Path) -> list[Path]:
    """One PNG per task: % of the demonstrator per (dataset, method, demos), error bars over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for task in sorted({r["task"] for r in rows}):
        sub = [r for r in rows if r["task"] == task and r["percent_mean"] is not None]
        if not sub:
            continue
        fig, ax = plt.subplots(figsize=(max(4, 1.1 * len(sub)), 3.6))
        labels = [f"{r['dataset']}\n{r['method']} ({r['num_demos']}d)" for r in sub]
        ax.bar(range(len(sub)), [r["percent_mean"] for r in sub], yerr=[r["percent_std"] for r in sub], capsize=3)
        ax.axhline(100, color="k", ls="--", lw=1)
        ax.set_xticks(range(len(sub)), labels, fontsize=7)
        ax.set_ylabel("% of demonstrator (last eval)")
        ax.set_title(task)
        fig.tight_layout()
        p = Path(folder) / f"bars_{task}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
