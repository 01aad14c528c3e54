"""Model-based baselines run on the plant after the loop, for comparison (``--baseline``)."""

from __future__ import annotations

import os

import numpy as np

from topto.baselines import ORACLES, run_baseline
from topto.core.constraints import KinematicConstraints
from topto.core.errors import LearningError, MeasurementPending, PlantError, ToptoError, first_line
from topto.core.files import write_csv
from topto.core.jerk import jerk_limited
from topto.runs.layout import trajectory_columns
from topto.updates.violations import find_violations

__all__ = ["run_on_plant", "oracle_ratio", "VERIFY_RUNS"]

#: Most plant runs ``oracle-verified`` spends finding its torque derating.
VERIFY_RUNS = 10


def run_on_plant(name: str, path, limits, robot, grid, plant, out: str, *, margin: float = 0.0,
                 window: int = 1) -> dict:
    """Plan ``name`` on the nominal model (the oracles on the plant's own dynamics), run it on
    the plant (wrapped: through the safety gate and the torque trip), and report what the plant
    measured, judged as the loop judges its runs (``margin``, ``window``). ``oracle-verified``
    is then planned again on derated torque limits until its run is clean.

    With a jerk limit (``limits["jerk"]``), each plan is run as topto runs its own: averaged over
    the shortest window that keeps it within the limit (:func:`~topto.core.jerk.jerk_limited`; the
    safety gate refuses anything else); ``T_planned`` is then the planner's own T."""
    dynamics = plant.true_dynamics() if name in ORACLES else None
    jerk = limits.get("jerk")
    kinematic = KinematicConstraints(path, limits["velocity"], limits["acceleration"])

    def runnable(trajectory):
        return trajectory if jerk is None else jerk_limited(trajectory, jerk, kinematic)

    try:
        result = run_baseline(name, path, limits, robot.model, tuple(grid), dynamics=dynamics)
        executed = runnable(result.trajectory)
    except ToptoError as exc:
        return {"error": first_line(exc)}
    record = {"T": executed.duration, "plan_s": result.plan_s,
              "model": "the plant's own" if name in ORACLES else "nominal",
              "model_peak_ratio": result.model_peak_ratio.tolist(), "limit_shrink": result.shrink}
    if jerk is not None:
        record.update(T_planned=result.trajectory.duration, jerk_window=executed.window)

    def judged(trajectory):
        try:
            measurement = plant.execute(trajectory)
        except PlantError as exc:
            # An over-torque trip with the samples before it: a run over the limit, judged as one.
            if getattr(exc, "kind", None) != "over-torque" or exc.measurement is None:
                raise
            measurement = exc.measurement
        return measurement, find_violations(trajectory, measurement, limits["torque"], margin=margin, window=window)

    try:
        trajectory = executed
        measurement, violations = judged(trajectory)
        if name == "oracle-verified":
            def plan(factor):
                derated = {**limits, "torque": np.asarray(limits["torque"], float) * factor}
                return runnable(run_baseline(name, path, derated, robot.model, tuple(grid),
                                             dynamics=dynamics).trajectory)
            trajectory, measurement, violations, derating = _derated_until_clean(plan, judged, trajectory,
                                                                                measurement, violations, margin)
            record.update(derating, T=trajectory.duration)
    except MeasurementPending:
        raise                              # a hand-out plant: measured like a loop run, then --resume
    except (ToptoError, ValueError, ArithmeticError, RuntimeError) as exc:
        record["executed"] = False
        record["error"] = first_line(exc)
        return record
    record.update(executed=True, violations=violations.count,
                  max_torque_ratio=violations.peak_ratio.tolist(), samples=int(measurement.t.size))
    folder = os.path.join(out, "baselines", name)
    write_csv(os.path.join(folder, "trajectory.csv"), trajectory_columns(trajectory.sample(1e-3)),
              robot.joint_names)
    write_csv(os.path.join(folder, "measurement.csv"),
              [("t", measurement.t), ("q", measurement.q), ("tau", measurement.tau)], robot.joint_names)
    return record


def _derated_until_clean(plan, judged, trajectory, measurement, violations, margin: float = 0.0):
    """The oracle planned again with each joint judged over derated by what its run measured
    (``factor_j /= peak_j / (1 − margin)``, the peak over the samples judged over), until a run is
    clean, in at most :data:`VERIFY_RUNS` runs. What makes the oracle's run go over is what no
    rigid-body model holds — the servo's tracking transients, sensor noise — so the engineer's
    answer is a derated limit on that joint, not a slower trajectory everywhere. Returns the clean
    trajectory, its measurement and judgement, and a record (``torque_derating`` per joint,
    ``verify_runs``, ``first_run_*``)."""
    first = {"first_run_violations": violations.count, "first_run_peak_ratio": violations.peak_ratio.tolist(),
             "first_run_T": trajectory.duration}
    factor = np.ones(violations.peak_ratio.size)
    runs = 1
    while violations.count:
        if runs >= VERIFY_RUNS:
            raise LearningError(f"oracle-verified: still over the limits after {runs} runs (torque limits "
                                f"derated to {np.round(factor, 3).tolist()})")
        # Per joint, the largest ratio among the samples judged over; a joint is over when that
        # reaches the judging threshold (a sample is judged over on any joint).
        judged_peak = np.max(np.where(violations.over[:, None], violations.ratio, 0.0), axis=0) / (1.0 - margin)
        over = judged_peak >= 1.0
        if not np.any(over):             # judged over by the median filter alone: the worst joint
            over[int(np.argmax(judged_peak))] = True
        factor = factor / np.where(over, np.maximum(judged_peak, 1.0) * (1 + 1e-3), 1.0)
        trajectory = plan(factor)
        measurement, violations = judged(trajectory)
        runs += 1
    return trajectory, measurement, violations, {**first, "torque_derating": factor.tolist(), "verify_runs": runs}


def oracle_ratio(summary: dict, name: str) -> None:
    """``final.T_over_oracle`` against ``oracle-verified`` (the continuous optimum on the plant's own
    dynamics, its over-limit joints derated until its run is clean) once it is known and the final
    run is clean."""
    oracle = summary["baselines"][name]
    if name == "oracle-verified" and "T" in oracle and oracle.get("executed") \
            and summary["final"].get("status") == "violation-free":
        summary["final"]["T_over_oracle"] = summary["final"]["T"] / oracle["T"]
