"""T / T_dp and wall times of ``q-learning`` on the paper's grids.

    python plugins/topto-qlearning/benchmarks/bench.py [--seeds 3] [--cases line,cosine] [--opt key=value ...]

Numba compilation is excluded (the kernels are warmed up first); learn_s is the
learner's own wall time, init included.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("TOPTO_DISABLE_PLUGIN_AUTOLOAD", "1")

import numpy as np

from topto.core.constraints import KinematicConstraints
from topto.core.problem import build_problem
from topto.learners.dp import DPLearner
from topto.paths.cartesian import cosine, line
from topto.robots import PAPER_ACCELERATION
from topto.robots.robot import load_robot
from topto_qlearning import _kernels
from topto_qlearning.learner import QLearner

GRIDS = {"line": (line, 350, 500), "cosine": (cosine, 550, 500)}


def _value(text):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--cases", default="line,cosine")
    ap.add_argument("--opt", action="append", default=[], help="learner option key=value")
    ap.add_argument("--relearn", action="store_true", help="also time a relearn after marking 5 path states")
    args = ap.parse_args()
    opts = {k: _value(v) for k, v in (o.split("=", 1) for o in args.opt)}
    t = time.perf_counter()
    _kernels.warm_up()
    print(f"numba warm-up {time.perf_counter() - t:.2f} s")
    robot = load_robot("topto6")
    for case in args.cases.split(","):
        make, n, m = GRIDS[case]
        problem = build_problem(KinematicConstraints(make(robot), robot.velocity, PAPER_ACCELERATION), n, m)
        dp = DPLearner().learn(problem)
        print(f"{case} ({n}x{m}): dp T = {dp.T:.6f} s in {dp.learn_s * 1e3:.1f} ms")
        for seed in range(args.seeds):
            r = QLearner(seed=seed, **opts).learn(problem)
            line_ = (f"  seed {seed}: T/T_dp = {r.T / dp.T:.6f}  {r.status:11s} learn {r.learn_s:5.2f} s  "
                     f"episodes {r.episodes:7d}  first success ep {r.first_success_episode} "
                     f"at {r.first_success_s:.2f} s")
            if args.relearn:
                marked = np.zeros(problem.grid.shape, bool)
                for c in np.linspace(n // 5, 4 * n // 5, 5).astype(int):
                    marked[c, r.path[c]] = True
                t = time.perf_counter()
                rr = QLearner(seed=seed, **opts).learn(problem.with_marked(marked), state=r.state)
                dp2 = DPLearner().learn(problem.with_marked(marked))
                line_ += (f"  | relearn {time.perf_counter() - t:.3f} s, {rr.episodes} ep, "
                          f"T/T_dp {rr.T / dp2.T:.6f} {rr.status}")
            print(line_, flush=True)


if __name__ == "__main__":
    main()
