"""Boundary velocities on the plant: runs, overload and T of laws that start and end moving (issue 19).

Each case runs on MuJoCo with the ``default`` mismatch (``--mismatch``: another), as the headline job does (the paper's
cosine and the joint-space pick-and-place of ``examples/paths/topto6_pick_place.csv``), planned
with ``--start-velocity`` and ``--end-velocity`` set to each ``--fractions`` of the most the
kinematic limits allow at that end (the maximum-velocity curve at s = 0 and s = 1), the same
seed each time; fraction 0 is the plan from rest to rest.

Per plan it prints the boundary velocities [1/s], runs to the first violation-free run (step 1's
included) and in all (the loop goes on while the update expects a faster law), the largest
|τ|/τmax any run measured, T of step 1 and of the final run, and the
largest tracking error of the final run over its first 20 ms and over the whole run [mrad]
(the simulated servo starts the arm at the first state, velocity included).

    python benchmarks/bench_boundary.py [--cases cosine,pick] [--fractions 0,0.5,0.9] [--seed 0] [--mismatch default]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = {"cosine": "cosine", "pick": os.path.join(HERE, "..", "examples", "paths", "topto6_pick_place.csv")}


def end_speeds(case: str) -> tuple[float, float]:
    """The most the kinematic limits allow at s = 0 and s = 1 on ``case`` [1/s]."""
    from topto.app.options import PlanConfig
    from topto.app.wiring import load_path
    from topto.core.constraints import KinematicConstraints
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    robot = load_robot("topto6")
    path = load_path(PlanConfig(path=CASES[case]), robot)
    limits = resolve_limits(robot)
    mvc = KinematicConstraints(path, limits["velocity"], limits["acceleration"]).mvc(np.array([0.0, 1.0]))
    return float(mvc[0]), float(mvc[1])


def _start_error(folder: str, dof: int, within: float = 0.02) -> float:
    """Largest |q_ref − q_measured| over the first ``within`` seconds of a run folder [rad]."""
    ref = np.genfromtxt(os.path.join(folder, "trajectory.csv"), delimiter=",", names=True)
    got = np.genfromtxt(os.path.join(folder, "measurement.csv"), delimiter=",", names=True)
    early = got["t"] <= within
    worst = 0.0
    for j in range(1, dof + 1):
        wanted = np.interp(got["t"][early], ref["t"], ref[f"q_joint{j}"])
        worst = max(worst, float(np.max(np.abs(wanted - got[f"q_joint{j}"][early]))))
    return worst


def run(case: str, start: float, end: float, seed: int, mismatch: str = "default") -> dict:
    from topto.app.options import PlanConfig
    from topto.app.plan import plan
    from topto.core.errors import ToptoError

    out = os.path.join(tempfile.mkdtemp(prefix="bench-boundary-"), "run")
    config = PlanConfig(path=CASES[case], plant="mujoco", seed=seed, out=out, start_velocity=start,
                        end_velocity=end, mismatch=mismatch)
    t0 = time.perf_counter()
    try:
        summary = plan(config).summary
    except ToptoError as exc:          # the loop stopped (the summary says why): a figure too
        with open(os.path.join(out, "summary.json")) as fh:
            summary = json.load(fh)
        summary["final"] = {**(summary.get("final") or {}), "status": f"{summary['final']['status']}: {exc}"}
    runs = summary["interactions"]
    clean = [r["k"] for r in runs if r["violations"] == 0]
    final = runs[-1]
    dof = len(summary["joint_names"])
    return {"case": case, "start": start, "end": end, "status": summary["final"]["status"],
            "wall_s": time.perf_counter() - t0, "runs": len(runs),
            "runs_to_clean": (clean[0] + 1) if clean else None,
            "worst_ratio": max(max(r["max_torque_ratio"]) for r in runs),
            "T_step1": runs[0]["T"], "T_final": final["T"],
            "start_mrad": 1e3 * _start_error(os.path.join(out, "interactions", f"{final['k']:03d}"), dof),
            "tracking_mrad": 1e3 * max(final["tracking_error_max"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default="cosine,pick")
    parser.add_argument("--fractions", default="0,0.5,0.9",
                        help="boundary velocities as fractions of the most the limits allow at each end")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mismatch", default="default", help="the plant's mismatch profile (payload, friction, …)")
    args = parser.parse_args()
    records = []
    for case in args.cases.split(","):
        top = end_speeds(case)
        for fraction in (float(f) for f in args.fractions.split(",")):
            r = run(case, fraction * top[0], fraction * top[1], args.seed, args.mismatch)
            records.append({**r, "fraction": fraction})
            print(f"# {case} at {fraction:g} of the ends' most: {r['status']} after {r['runs']} runs, "
                  f"{r['wall_s']:.0f} s", flush=True)
    print("| case | ṡ(0), ṡ(1) [1/s] | runs to clean | worst |τ|/τmax of any run | T step 1 [s] | T final [s] | "
          "vs from rest | tracking first 20 ms [mrad] | tracking final run [mrad] |")
    print("|---|---|---|---|---|---|---|---|---|")
    rest = {r["case"]: r for r in records if r["fraction"] == 0.0}
    for r in records:
        base = rest.get(r["case"])
        done = r["status"].startswith("violation-free")
        vs = "–" if base is None or r is base or not done else f"{100 * (r['T_final'] / base['T_final'] - 1):+.1f}%"
        print(f"| {r['case']} | {r['start']:.3f}, {r['end']:.3f} | {r['runs_to_clean'] or 'none'} of {r['runs']} | "
              f"{r['worst_ratio']:.3f} | {r['T_step1']:.4f} | {r['T_final']:.4f} | {vs} | "
              f"{r['start_mrad']:.2f} | {r['tracking_mrad']:.2f} |")
    for r in records:
        if not r["status"].startswith("violation-free"):
            print(f"\n{r['case']} at {r['fraction']:g}: {r['status']}")


if __name__ == "__main__":
    main()
