"""Benchmark of the step-1 learners on the paper's grids (issue #2's bar).

Prints, for the line (350×500) and cosine (550×500) paths on the bundled arm:
dp time and T; topto-sarsa wall time and episodes to the first success and to
convergence; T of each learner and T / T_dp. Numba compile time is measured
apart (first call on a tiny problem) and excluded from every figure.

    python benchmarks/bench_learners.py [--seeds 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="topto-sarsa/sarsa seeds per case")
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs per seed; wall times are the median (this shared 2-core VM is noisy)")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()

    t0 = time.perf_counter()
    from topto.core.constraints import KinematicConstraints
    from topto.core.problem import build_problem
    from topto.learners.dp import DPLearner
    from topto.learners.sarsa import SarsaLearner
    from topto.learners.topto_sarsa import ToptoSarsaLearner
    from topto.paths.cartesian import cosine, line
    from topto.robots import PAPER_ACCELERATION
    from topto.robots.robot import load_robot

    robot = load_robot("topto6")
    # Numba compile (or cache load), timed apart on a tiny problem.
    t1 = time.perf_counter()
    tiny = build_problem(KinematicConstraints(line(robot, samples=50), robot.velocity, PAPER_ACCELERATION), 20, 20)
    DPLearner().learn(tiny)
    ToptoSarsaLearner(max_episodes=2000).learn(tiny)
    SarsaLearner(max_episodes=2000).learn(tiny)
    compile_s = time.perf_counter() - t1
    print(f"numba compile / cache load: {compile_s:.2f} s (import + robot {t1 - t0:.2f} s)")

    results = {"compile_s": compile_s, "cases": {}}
    for name, factory, grid in (("line", line, (350, 500)), ("cosine", cosine, (550, 500))):
        path = factory(robot)
        problem = build_problem(KinematicConstraints(path, robot.velocity, PAPER_ACCELERATION), *grid)
        dp_runs = [DPLearner().learn(problem) for _ in range(7)]
        dp_s = statistics.median(r.learn_s for r in dp_runs)
        t_dp = dp_runs[0].T
        case = {"grid": list(grid), "actions": problem.action_count, "dp_s": dp_s, "T_dp": t_dp,
                "topto-sarsa": [], "sarsa": []}
        for seed in range(args.seeds):
            for cls in (ToptoSarsaLearner, SarsaLearner):
                runs = [cls(seed=seed).learn(problem) for _ in range(args.repeats)]
                r = runs[0]   # seeded: every repeat gives the same trajectory and episodes
                assert all(x.T == r.T and x.episodes == r.episodes for x in runs)
                first = [x.first_success_s for x in runs if x.first_success_s is not None]
                case[cls.name].append({
                    "seed": seed, "T": r.T, "T_over_dp": r.T / t_dp, "status": r.status,
                    "first_success_episode": r.first_success_episode,
                    "first_success_s": statistics.median(first) if first else None,
                    "first_success_s_range": [min(first), max(first)] if first else None,
                    "episodes": r.episodes, "learn_s": statistics.median(x.learn_s for x in runs)})
        results["cases"][name] = case

    print()
    print(f"{'case':8} {'learner':12} {'seed':>4} {'T [s]':>8} {'T/T_dp':>8} {'1st ep':>7} "
          f"{'1st [s]':>8} {'episodes':>8} {'conv [s]':>8} status")
    for name, case in results["cases"].items():
        print(f"{name:8} {'dp':12} {'':>4} {case['T_dp']:8.4f} {1:8.4f} {'':>7} {case['dp_s']:8.4f} "
              f"{'':>8} {case['dp_s']:8.4f} solved  ({case['grid'][0]}x{case['grid'][1]}, "
              f"{case['actions']} actions)")
        for learner in ("topto-sarsa", "sarsa"):
            for r in case[learner]:
                fs = f"{r['first_success_s']:8.3f}" if r["first_success_s"] is not None else f"{'-':>8}"
                print(f"{name:8} {learner:12} {r['seed']:4d} {r['T']:8.4f} {r['T_over_dp']:8.4f} "
                      f"{r['first_success_episode'] or '-':>7} {fs} {r['episodes']:8d} "
                      f"{r['learn_s']:8.3f} {r['status']}")
    print()
    for name, case in results["cases"].items():
        ts = case["topto-sarsa"]
        lo = min(r["first_success_s_range"][0] for r in ts)
        hi = max(r["first_success_s_range"][1] for r in ts)
        print(f"{name}: topto-sarsa first success median {statistics.median(r['first_success_s'] for r in ts):.3f} s "
              f"(all runs {lo:.3f}-{hi:.3f} s), converged T/T_dp max "
              f"{max(r['T_over_dp'] for r in ts):.4f}; dp {1000 * case['dp_s']:.1f} ms")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
