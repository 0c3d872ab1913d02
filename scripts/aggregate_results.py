#!/usr/bin/env python
"""Regenerate ``benchmarks/RESULTS.md`` and per-task bar charts from ``benchmarks/results/*.json``.

    python scripts/aggregate_results.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from torchrl_mlirl.checkpoint import atomic_write_text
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
    print(f"{len(rows)} cells -> {a.out}; charts: {[str(c) for c in charts]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
