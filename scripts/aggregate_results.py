#!/usr/bin/env python
"""Regenerate ``benchmarks/RESULTS.md``, per-task bar charts (``bars_<task>.png``) and, per task × dataset × demos,
learning curves with a band over seeds (``curves_<task>-<dataset>-d<demos>.png``, one line per method) from
``benchmarks/results/*.json``, and the runs of ``--also`` folders (default: the stability ablations' results)
made under a cell's current setting. The charts go to ``plots/`` beside ``--out`` (``benchmarks/plots/``).

    python scripts/aggregate_results.py

After a per-task config file adopts a change, ``--retire NAME`` first files the runs it retired away into
``benchmarks/results/earlier/NAME/`` (``torchrl_mlirl.results.retire``): it moves the runs of ``--results`` whose
setting is not their cell's current one any more, and, with ``--retire-fields``, copies the ``--also`` runs that
differ from their cell's current setting in those fields only (the stability rows that were the headline). Add a
paragraph on NAME to ``benchmarks/results/earlier/README.md``. ``--dry-run`` lists what it would move, and stops.

    python scripts/aggregate_results.py --retire walker2d_me_50k --retire-fields num_iters
"""

from __future__ import annotations

import argparse
import sys

from torchrl_mlirl.results import DEFAULT_ALSO, retire, write_results


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default="benchmarks/results")
    p.add_argument("--out", default="benchmarks/RESULTS.md")
    p.add_argument("--also", nargs="*", default=list(DEFAULT_ALSO),
                   help="folders (searched recursively) whose runs of a cell's current setting count too")
    p.add_argument("--retire", metavar="NAME", help="first move the runs of earlier settings to earlier/NAME/")
    p.add_argument("--retire-fields", nargs="+", default=(), metavar="FIELD",
                   help="with --retire: also copy the --also runs that differ from today's setting in these only")
    p.add_argument("--dry-run", action="store_true", help="with --retire: list what it would move and stop")
    a = p.parse_args(argv)
    if (a.retire_fields or a.dry_run) and not a.retire:
        p.error("--retire-fields and --dry-run go with --retire NAME")
    if a.retire:
        try:
            moves = retire(a.results, a.retire, also=tuple(a.also), fields=tuple(a.retire_fields), dry_run=a.dry_run)
        except FileExistsError as e:
            p.error(str(e))
        for src, dst, how in moves:
            print(f"{'would be ' if a.dry_run else ''}{how}: {src} -> {dst}")
        print(f"{len(moves)} files {'to file away' if a.dry_run else 'filed away'} under earlier/{a.retire}/")
        if a.dry_run:
            return 0
    cmd = "python scripts/aggregate_results.py" + ("" if a.results == "benchmarks/results" else f" --results {a.results}")
    if a.also != list(DEFAULT_ALSO):
        cmd += " --also" + "".join(f" {x}" for x in a.also)
    rows, charts = write_results(a.results, a.out, cmd, also=tuple(a.also))
    print(f"{len(rows)} cells -> {a.out}; charts: {[str(c) for c in charts]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
