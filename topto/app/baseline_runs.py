"""Model-based baselines run on the plant after the loop, for comparison (``--baseline``)."""

from __future__ import annotations

import os

from topto.baselines import run_baseline
from topto.core.errors import MeasurementPending, ToptoError, first_line
from topto.core.files import write_csv
from topto.runs.layout import trajectory_columns
from topto.updates.violations import find_violations

__all__ = ["run_on_plant", "oracle_ratio"]


def run_on_plant(name: str, path, limits, robot, grid, plant, out: str) -> dict:
    """Plan ``name`` on the nominal model, run it on the plant (wrapped: through the safety
    gate and the torque trip), and report what the plant measured."""
    dynamics = plant.true_dynamics() if name == "oracle" else None
    try:
        result = run_baseline(name, path, limits, robot.model, tuple(grid), dynamics=dynamics)
    except ToptoError as exc:
        return {"error": first_line(exc)}
    record = {"T": result.trajectory.duration, "plan_s": result.plan_s,
              "model": "the plant's own" if name == "oracle" else "nominal",
              "model_peak_ratio": result.model_peak_ratio.tolist(), "limit_shrink": result.shrink}
    try:
        measurement = plant.execute(result.trajectory)
    except MeasurementPending:
        raise                              # a hand-out plant: measured like a loop run, then --resume
    except (ToptoError, ValueError, ArithmeticError, RuntimeError) as exc:
        record["executed"] = False
        record["error"] = first_line(exc)
        return record
    violations = find_violations(result.trajectory, measurement, limits["torque"])
    record.update(executed=True, violations=violations.count,
                  max_torque_ratio=violations.peak_ratio.tolist(), samples=int(measurement.t.size))
    folder = os.path.join(out, "baselines", name)
    write_csv(os.path.join(folder, "trajectory.csv"), trajectory_columns(result.trajectory.sample(1e-3)),
              robot.joint_names)
    write_csv(os.path.join(folder, "measurement.csv"),
              [("t", measurement.t), ("q", measurement.q), ("tau", measurement.tau)], robot.joint_names)
    return record


def oracle_ratio(summary: dict, name: str) -> None:
    """``final.T_over_oracle`` once the oracle baseline is known and the final run is clean."""
    oracle = summary["baselines"][name]
    if name == "oracle" and "T" in oracle and summary["final"].get("status") == "violation-free":
        summary["final"]["T_over_oracle"] = summary["final"]["T"] / oracle["T"]
