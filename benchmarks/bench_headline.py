"""Wall time of the README's main job, ``topto plan --plant mujoco --path cosine``, and where it goes.

Runs the command ``--runs`` times from a warm numba cache and ``--cold`` times from an empty
one (a fresh ``NUMBA_CACHE_DIR``, as on a fresh install), each in an empty temporary folder,
with the ``topto`` next to this interpreter. Prints each run's wall time and, from its
``summary.json``, the kernels' compilation (``numba_warmup_s``), step 1's learning time, the
mean refit time and the plant's time per run; then min / median / max of the walls. Every run
must end violation-free. ``--report`` times ``topto report`` on the last warm run (its figures,
``report.html`` and ``motion.html``) that many times; ``--reproduce`` times ``topto reproduce``
the same way (warm).

    python benchmarks/bench_headline.py [--runs 3] [--cold 1] [--report 0] [--reproduce 0]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

TOPTO = os.path.join(os.path.dirname(sys.executable), "topto")
COMMAND = ["plan", "--plant", "mujoco", "--path", "cosine"]


def _run(args: list[str], cold: bool) -> tuple[float, str]:
    folder = tempfile.mkdtemp(prefix="topto-bench-")
    env = dict(os.environ)
    if cold:
        env["NUMBA_CACHE_DIR"] = os.path.join(folder, "numba-cache")
    start = time.perf_counter()
    done = subprocess.run([TOPTO, *args], cwd=folder, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        print(done.stdout[-2000:])
        raise SystemExit(f"topto {' '.join(args)} failed with exit status {done.returncode}")
    return wall, folder


def _describe(folder: str) -> str:
    files = sorted(glob.glob(os.path.join(folder, "runs", "plan-*", "summary.json")))
    if not files:
        return ""
    with open(files[-1], encoding="utf-8") as f:
        s = json.load(f)
    final = s["final"]
    if final.get("status") != "violation-free":
        raise SystemExit(f"the run ended {final.get('status')}, not violation-free")
    plant = [r["plant_s"] * 1e3 for r in s["interactions"]]
    refit = final["relearn_s"] / final["relearns"] if final.get("relearns") else 0.0
    return (f"compile {s['numba_warmup_s']:.2f} s, step 1 learning {s['step1']['learn_s'] * 1e3:.1f} ms, "
            f"{final['interactions']} runs, refit {refit:.2f} s mean, plant {min(plant):.0f}–{max(plant):.0f} ms "
            f"per run, T = {final['T']:.4f} s")


def _series(name: str, args: list[str], count: int, cold: bool) -> str | None:
    """Run ``args`` ``count`` times and print the walls; return the last run's folder."""
    walls, folder = [], None
    for k in range(count):
        wall, folder = _run(args, cold)
        walls.append(wall)
        print(f"{name} {k}: {wall:.1f} s  ({_describe(folder)})", flush=True)
    _spread(name, walls)
    return folder


def _spread(name: str, walls: list[float]) -> None:
    if walls:
        print(f"{name}: min {min(walls):.1f} s, median {statistics.median(walls):.1f} s, max {max(walls):.1f} s "
              f"over {len(walls)}", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs from a warm numba cache")
    parser.add_argument("--cold", type=int, default=1, help="runs from an empty numba cache")
    parser.add_argument("--report", type=int, default=0, help="runs of topto report on the last warm run")
    parser.add_argument("--reproduce", type=int, default=0, help="runs of topto reproduce (warm)")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}", flush=True)
    _run(COMMAND, cold=False)                      # the warm cache exists before the warm runs
    _series("cold", COMMAND, args.cold, cold=True)
    last = _series("warm", COMMAND, args.runs, cold=False)
    if last is not None and args.report:
        run_dir = sorted(glob.glob(os.path.join(last, "runs", "plan-*")))[-1]
        walls = []
        for k in range(args.report):
            start = time.perf_counter()
            subprocess.run([TOPTO, "report", run_dir], stdout=subprocess.DEVNULL, check=True)
            walls.append(time.perf_counter() - start)
            print(f"report {k}: {walls[-1]:.1f} s", flush=True)
        _spread("report", walls)
    _series("reproduce", ["reproduce"], args.reproduce, cold=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
