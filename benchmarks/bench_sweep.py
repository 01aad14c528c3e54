"""A 24-case sweep on 1 and on 2 local workers, and on a Dask LocalCluster (issue 9's bar).

The cases: line and cosine × topto-sarsa-plus and topto-sarsa × markings transition and
paper × seeds 0–2, on MuJoCo with the default mismatch. Prints the wall time of each
executor, the speed-up of 2 workers over 1, and whether every case's figures (timings
aside) are identical across executors.

    python benchmarks/bench_sweep.py [--dask/--no-dask]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

SWEEP = """
[axes]
path = ["line", "cosine"]
learner = ["topto-sarsa-plus", "topto-sarsa"]
marking = ["transition", "paper"]
seed = [0, 1, 2]

[fixed]
plant = "mujoco"
mismatch = "default"
max_interactions = 50
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster run")
    args = ap.parse_args()

    from topto.app.sweep import figures_by_case, load_sweep, run_sweep
    from topto.learners import _kernels

    _kernels.warm_up()                       # the numba cache is on disk before any worker starts
    with tempfile.TemporaryDirectory() as tmp:
        file = os.path.join(tmp, "sweep.toml")
        with open(file, "w", encoding="utf-8") as fh:
            fh.write(SWEEP)
        sweep = load_sweep(file)
        walls, tables = {}, {}
        runs = [("1 worker", {"workers": 1}), ("2 workers", {"workers": 2})]
        for label, kwargs in runs:
            out = os.path.join(tmp, label.replace(" ", "-"))
            t0 = time.perf_counter()
            rows = run_sweep(sweep, out, **kwargs)
            walls[label] = time.perf_counter() - t0
            tables[label] = figures_by_case(out)
            print(f"{label:>10}: {len(rows)} cases in {walls[label]:.1f} s "
                  f"({sum(r['status'] == 'violation-free' for r in rows)} violation-free)", flush=True)
        if not args.no_dask:
            from distributed import LocalCluster

            out = os.path.join(tmp, "dask")
            t0 = time.perf_counter()
            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None) as cluster:
                run_sweep(sweep, out, scheduler=cluster.scheduler_address)
            walls["dask"] = time.perf_counter() - t0
            tables["dask"] = figures_by_case(out)
            print(f"{'dask':>10}: 2 workers on a LocalCluster in {walls['dask']:.1f} s (cluster start included)")
        print(f"speed-up of 2 workers over 1: {walls['1 worker'] / walls['2 workers']:.2f}× (bar: ≥ 1.7×)")
        same = all(t == tables["1 worker"] for t in tables.values())
        print(f"identical figures, case by case, across {', '.join(tables)}: {same}")


if __name__ == "__main__":
    main()
