#!/usr/bin/env python
"""Regenerate ``benchmarks/RESULTS.md``, per-task bar charts and, per task × dataset × demos, learning curves with a
band over seeds (``curves_<task>-<dataset>-d<demos>.png``, one line per method) from ``benchmarks/results/*.json``.

    python scripts/aggregate_results.py
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from torchrl_mlirl.checkpoint import atomic_write_text
from torchrl_mlirl.plotting import plot_seed_bands
from torchrl_mlirl.results import aggregate, bar_charts, compare_at_step, load_summaries, results_markdown


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default="benchmarks/results")
    p.add_argument("--out", default="benchmarks/RESULTS.md")
    a = p.parse_args(argv)
    summaries = load_summaries(a.results)
    rows = aggregate(summaries)
    cmd = "python scripts/aggregate_results.py" + ("" if a.results == "benchmarks/results" else f" --results {a.results}")
    md = results_markdown(rows, cmd, compare_at_step(summaries, by="method"),
                          compare_at_step(summaries, by="num_demos"))
    atomic_write_text(md, a.out)
    charts = bar_charts(rows, Path(a.out).parent)
    cells: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for s in summaries:
        cells[(s["task"], s["dataset"], s["num_demos"])][s["method"]].append(s)
    for (task, dataset, demos), by_method in sorted(cells.items()):
        path = Path(a.out).parent / f"curves_{task}-{dataset}-d{demos}.png"
        plot_seed_bands(dict(sorted(by_method.items())), path, f"{task} {dataset}, {demos} demos: mean ± std over "
                        "seeds", window=10)
        charts.append(path)
    print(f"{len(rows)} cells -> {a.out}; charts: {[str(c) for c in charts]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
