"""Jerk limits on the plant: servo spikes, tracking error, runs and T, with and without (issue 19).

Four cases on MuJoCo with the ``default`` mismatch, as the headline job runs them: the paper's
cosine (``topto plan --plant mujoco --path cosine``) and line, the joint-space pick-and-place of
``examples/paths/topto6_pick_place.csv`` and the three-move program ``examples/programs/pick_place``
(whose junction velocities it prints). Each is planned twice with the same seed, without a
jerk limit and with ``--jerk-limit`` = ``--level`` × each joint's acceleration limit per second
(100/s: every joint from rest to its full acceleration in 10 ms at the least), COPP's
``copp`` and (with the limit) ``copp-jerk`` baselines run on the plant beside.

Per plan it prints:

- runs to the first violation-free run (step 1's included) and T of step 1 and of the final run;
- the servo's torque spike: the largest ``|τ_measured − τ_rigid(reference)| / τmax`` over the
  run's samples, ``τ_rigid`` the plant's own rigid-body dynamics with its friction and bias along
  the reference (what a perfect servo would measure): the part of the torque that is the
  drive's feedback answering the reference, largest at the steps of s̈;
- the largest tracking error of the final run [mrad];
- the largest jerk ratio ``|Δq̈ / Δt| / J`` over every sample sent to the plant (from rest).

    python benchmarks/bench_jerk.py [--cases cosine,line,pick,program] [--level 100] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = {"cosine": "cosine", "line": "line",
         "pick": os.path.join(HERE, "..", "examples", "paths", "topto6_pick_place.csv"),
         "program": os.path.join(HERE, "..", "examples", "programs", "pick_place")}


def _columns(file: str, prefix: str, dof: int) -> np.ndarray:
    data = np.genfromtxt(file, delimiter=",", names=True)
    return np.column_stack([data[f"{prefix}_joint{j}"] for j in range(1, dof + 1)]), data["t"]


def _spike(folder: str, dynamics: dict, torque: np.ndarray) -> tuple[float, int]:
    """Largest |τ_measured − τ_rigid(reference)| / τmax of a run folder and its joint (1-based)."""
    from topto.baselines.model import inverse_dynamics

    dof = torque.size
    tau, t = _columns(os.path.join(folder, "measurement.csv"), "tau", dof)
    ref = {k: _columns(os.path.join(folder, "trajectory.csv"), k, dof) for k in ("q", "qd", "qdd")}
    q, qd, qdd = (np.column_stack([np.interp(t, ref[k][1], ref[k][0][:, j]) for j in range(dof)])
                  for k in ("q", "qd", "qdd"))
    model = dynamics["model"]
    rigid = inverse_dynamics(model, model.createData(), q, qd, qdd)
    rigid = rigid + dynamics["coulomb"] * np.sign(qd) + dynamics["viscous"] * qd + dynamics["bias"]
    ratio = np.abs(tau - rigid) / torque
    k, j = np.unravel_index(np.argmax(ratio), ratio.shape)
    return float(ratio[k, j]), int(j) + 1


def _jerk_sent(folder: str, jerk: np.ndarray) -> float:
    """Largest |q⃛| / J of the reference a run folder sent (finite differences, from rest)."""
    qdd, t = _columns(os.path.join(folder, "trajectory.csv"), "qdd", jerk.size)
    step = np.diff(np.vstack([np.zeros((1, jerk.size)), qdd]), axis=0) / (t[1] - t[0])
    return float(np.max(np.abs(step) / jerk))


def _true_dynamics(config):
    from topto.app.wiring import create, plant_context, preflight
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    checked = preflight(config)
    robot = load_robot(config.robot)
    limits = resolve_limits(robot, config.velocity, config.acceleration, config.torque, config.jerk)
    with create(checked, "plant", plant_context(config, robot, limits, checked.profile, tempfile.mkdtemp())) as plant:
        return plant.true_dynamics(), limits


def run(case: str, level: float | None, seed: int) -> dict:
    from topto.app.options import PlanConfig
    from topto.app.plan import plan
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    acceleration = resolve_limits(load_robot("topto6"))["acceleration"]
    jerk = None if level is None else [float(v) for v in level * acceleration]
    baselines = ["copp"] if jerk is None else ["copp", "copp-jerk"]
    out = os.path.join(tempfile.mkdtemp(prefix="bench-jerk-"), "run")
    config = PlanConfig(path=CASES[case], plant="mujoco", seed=seed, out=out, jerk=jerk, baselines=baselines)
    t0 = time.perf_counter()
    result = plan(config)
    wall = time.perf_counter() - t0
    summary = result.summary
    dynamics, limits = _true_dynamics(config)
    torque = np.asarray(limits["torque"], float)
    runs = summary["interactions"]
    clean = [r["k"] for r in runs if r["violations"] == 0]
    final = runs[-1]

    def folder(k):
        return os.path.join(out, "interactions", f"{k:03d}")

    record = {
        "case": case, "jerk_level": level, "wall_s": wall, "status": summary["final"]["status"],
        "runs": len(runs), "runs_to_clean": (clean[0] + 1) if clean else None,
        "T_step1": runs[0]["T"], "T_final": final["T"],
        "spike_step1": _spike(folder(0), dynamics, torque), "spike_final": _spike(folder(final["k"]), dynamics, torque),
        "tracking_mrad": 1e3 * max(final["tracking_error_max"]),
        "relearn_s": statistics.mean([r["learn_s"] for r in runs[1:]]) if len(runs) > 1 else 0.0,
        "jerk_sent": None if jerk is None else max(_jerk_sent(folder(r["k"]), np.asarray(jerk)) for r in runs),
        "baselines": {},
        # A program's junctions: ṡ there on the final run (nonzero: the arm does not stop).
        "junction_sd": [j["sd"] for j in summary.get("program", {}).get("junctions", [])],
    }
    for name, b in summary.get("baselines", {}).items():
        where = os.path.join(out, "baselines", name)
        entry = {k: b.get(k) for k in ("T", "T_planned", "jerk_window", "plan_s", "violations", "error")}
        entry["peak"] = max(b["max_torque_ratio"]) if b.get("max_torque_ratio") else None
        if os.path.isfile(os.path.join(where, "measurement.csv")):
            entry["spike"] = _spike(where, dynamics, torque)
            entry["jerk_sent"] = None if jerk is None else _jerk_sent(where, np.asarray(jerk))
        record["baselines"][name] = entry
    return record


def _print(records: list[dict]) -> None:
    print("| case | jerk limit | runs to clean | T step 1 [s] | T final [s] | vs no limit | spike step 1 | "
          "spike final | tracking final [mrad] | max jerk sent / J | relearn mean [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    plain = {r["case"]: r for r in records if r["jerk_level"] is None}
    for r in records:
        base = plain.get(r["case"])
        vs = "–" if base is None or r is base else f"{100 * (r['T_final'] / base['T_final'] - 1):+.2f}%"
        level = "none" if r["jerk_level"] is None else f"{r['jerk_level']:g}/s × a"
        sent = "–" if r["jerk_sent"] is None else f"{r['jerk_sent']:.3f}"
        print(f"| {r['case']} | {level} | {r['runs_to_clean']} of {r['runs']} | {r['T_step1']:.4f} | "
              f"{r['T_final']:.4f} | {vs} | {r['spike_step1'][0]:.3f} (j{r['spike_step1'][1]}) | "
              f"{r['spike_final'][0]:.3f} (j{r['spike_final'][1]}) | {r['tracking_mrad']:.2f} | {sent} | "
              f"{r['relearn_s']:.1f} |")
    for r in records:
        if r["junction_sd"]:
            level = "none" if r["jerk_level"] is None else f"{r['jerk_level']:g}/s × a"
            print(f"\n{r['case']} ({level}): ṡ at the junctions of the final run "
                  f"{', '.join(f'{v:.3f}' for v in r['junction_sd'])} 1/s")
    print()
    print("| case | jerk limit | baseline | T planned [s] | T run [s] | solve [s] | samples over | peak |τ|/τmax | "
          "spike | max jerk sent / J |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in records:
        level = "none" if r["jerk_level"] is None else f"{r['jerk_level']:g}/s × a"
        for name, b in r["baselines"].items():
            if b.get("error"):
                print(f"| {r['case']} | {level} | {name} | {b['error']} |||||||")
                continue
            planned = b["T_planned"] if b.get("T_planned") is not None else b["T"]
            spike = b.get("spike")
            sent = b.get("jerk_sent")
            print(f"| {r['case']} | {level} | {name} | {planned:.4f} | {b['T']:.4f} | {b['plan_s']:.3f} | "
                  f"{b['violations']} | {b['peak']:.3f} | "
                  f"{'–' if spike is None else f'{spike[0]:.3f} (j{spike[1]})'} | "
                  f"{'–' if sent is None else f'{sent:.3f}'} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default="cosine,line,pick,program")
    parser.add_argument("--level", type=float, default=100.0,
                        help="jerk limit of each joint as a multiple of its acceleration limit [1/s]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="write the records here too")
    args = parser.parse_args()
    records = []
    for case in args.cases.split(","):
        for level in (None, args.level):
            records.append(run(case, level, args.seed))
            print(f"# {case} jerk {level}: {records[-1]['status']} after {records[-1]['runs']} runs, "
                  f"{records[-1]['wall_s']:.0f} s", flush=True)
    _print(records)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(records, fh, indent=1)


if __name__ == "__main__":
    main()
