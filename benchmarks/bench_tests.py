"""Wall time of the README's test command, median of several runs.

Runs ``python -m pytest -q -n auto`` (one process per core, as the README's Quick start
line; the slow end-to-end tests left out, as there) ``--runs`` times from this checkout, in
the interpreter running this script, and prints each run's wall time and the min / median /
max. ``--marker slow`` times the slow tests CI runs beside it instead (``-m slow``). Every run
must pass; a failing run stops the benchmark with its exit status.

    python benchmarks/bench_tests.py [--runs 3] [--workers auto] [--marker slow]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--workers", default="auto", help="pytest-xdist's -n (0: one process)")
    parser.add_argument("--marker", default=None, help="pytest's -m (default: the README's run)")
    args = parser.parse_args()
    walls = []
    for k in range(args.runs):
        start = time.perf_counter()
        marker = [] if args.marker is None else ["-m", args.marker]
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", args.workers, "-p", "no:cacheprovider",
                               *marker],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        walls.append(time.perf_counter() - start)
        last = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
        print(f"run {k}: {walls[-1]:.1f} s  ({last})", flush=True)
        if done.returncode != 0:
            log = os.path.join(ROOT, "runs", f"bench-tests-failed-{k}.log")
            os.makedirs(os.path.dirname(log), exist_ok=True)
            with open(log, "w", encoding="utf-8") as fh:
                fh.write(done.stdout)
            print(f"run {k} failed: its whole output is in {log}")
            return done.returncode
    which = "the README's run" if args.marker is None else f"-m {args.marker}"
    print(f"test suite ({which}), -n {args.workers}, {os.cpu_count()} cores: min {min(walls):.1f} s, "
          f"median {statistics.median(walls):.1f} s, max {max(walls):.1f} s over {len(walls)} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
