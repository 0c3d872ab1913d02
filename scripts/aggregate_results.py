#!/usr/bin/env python
"""Regenerate ``benchmarks/RESULTS.md``, per-task bar charts (``bars_<task>.png``) and, per task × dataset × demos,
learning curves with a band over seeds (``curves_<task>-<dataset>-d<demos>.png``, one line per method) from
``benchmarks/results/*.json``, and the runs of ``--also`` folders (default: the stability ablations' results)
made under a cell's current setting. The charts go to ``plots/`` beside ``--out`` (``benchmarks/plots/``).

    python scripts/aggregate_results.py
"""

from __future__ import annotations

import argparse
import sys

from torchrl_mlirl.results import DEFAULT_ALSO, write_results


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default="benchmarks/results")
    p.add_argument("--out", default="benchmarks/RESULTS.md")
    p.add_argument("--also", nargs="*", default=list(DEFAULT_ALSO),
                   help="folders (searched recursively) whose runs of a cell's current setting count too")
    a = p.parse_args(argv)
    cmd = "python scripts/aggregate_results.py" + ("" if a.results == "benchmarks/results" else f" --results {a.results}")
    if a.also != list(DEFAULT_ALSO):
        cmd += " --also" + "".join(f" {x}" for x in a.also)
    rows, charts = write_results(a.results, a.out, cmd, also=tuple(a.also))
    print(f"{len(rows)} cells -> {a.out}; charts: {[str(c) for c in charts]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
