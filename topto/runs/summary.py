"""``summary.json``: what a run directory's runs add up to (its schema is in docs/run-directory.md).

Pure functions from the method's values to JSON-ready dicts; the recorder writes them.
"""

from __future__ import annotations

import time

import numpy as np

from topto import __version__
from topto.core.problem import PhaseProblem
from topto.learners.base import LearnResult
from topto.updates.base import Run

__all__ = ["SUMMARY_SCHEMA", "run_record", "step1_record", "step1_execution", "final_record", "stopped_record",
           "kinematic_peaks", "now"]

SUMMARY_SCHEMA = 2


def now() -> str:
    """Local time, as ``summary.json`` records it."""
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def kinematic_peaks(sample, velocity, acceleration) -> dict[str, np.ndarray]:
    """Peak |q̇| / v and |q̈| / a per joint over the samples [-]."""
    return {"velocity": np.max(np.abs(sample.qd), axis=0) / velocity,
            "acceleration": np.max(np.abs(sample.qdd), axis=0) / acceleration}


def run_record(run: Run) -> dict:
    """A run's entry in ``summary.json``'s ``interactions`` (and its folder's ``record.json``)."""
    info = run.measurement.info
    return {
        "k": run.k,
        "T": run.learned.T,
        "violations": run.violations.count,
        "violating_segments": int(run.violations.segments.size),
        "max_torque_ratio": run.violations.peak_ratio.tolist(),
        "marked": int(np.count_nonzero(run.marked)),
        "learn_s": run.learned.learn_s,
        "episodes": run.learned.episodes,
        "learn_status": run.learned.status,
        "plant_s": run.plant_s,
        "samples": int(run.measurement.t.size),
        "tracking_error_max": info.get("tracking_error_max"),
        "tracking_error_rms": info.get("tracking_error_rms"),
        "partial": bool(info.get("partial", False)),
        "verification": run.verification,
        "fault": run.fault,
        "stopped": run.stopped,
    }


def step1_record(learned: LearnResult, sample, limits: dict) -> dict:
    """``summary.json``'s ``step1``: the kinematic learning and its trajectory's peaks."""
    peaks = kinematic_peaks(sample, limits["velocity"], limits["acceleration"])
    return {
        "T": learned.T,
        "status": learned.status,
        "converged": learned.converged,
        "cap_hit": learned.cap_hit,
        "episodes": learned.episodes,
        "learn_s": learned.learn_s,
        "first_success_episode": learned.first_success_episode,
        "first_success_s": learned.first_success_s,
        "stall_resets": learned.stall_resets,
        "successes": learned.successes,
        "samples": int(sample.t.size),
        "peak_velocity_ratio": peaks["velocity"].tolist(),
        "peak_acceleration_ratio": peaks["acceleration"].tolist(),
    }


def step1_execution(run: Run, joint_names, plant_info) -> dict:
    """``summary.json``'s ``step1.execution``: what run 0 measured."""
    ratio = run.violations.peak_ratio
    return {
        "executed": True,
        "plant": plant_info,
        "samples": int(run.measurement.t.size),
        "peak_torque_ratio": ratio.tolist(),
        "max_torque_ratio": float(ratio.max()),
        "exceeded_joints": [joint_names[j] for j in np.flatnonzero(ratio > 1.0)],
    }


def final_record(summary: dict, run: Run, problem: PhaseProblem, status: str, error: str | None = None) -> dict:
    """``summary.json``'s ``final`` once the method ended after ``run``."""
    step1_T = summary["step1"]["T"]
    return {
        "status": status,
        "T": run.learned.T,
        "T_over_step1": run.learned.T / step1_T,
        "interactions": run.k + 1,
        "relearns": run.k,
        "violations": run.violations.count,
        "max_torque_ratio": run.violations.peak_ratio.tolist(),
        "marked_states": int(np.count_nonzero(problem.marked | run.marked)),
        "relearn_s": sum(r["learn_s"] for r in summary["interactions"][1:]),
        "plant_s": sum(r["plant_s"] for r in summary["interactions"]),
        "error": error,
    }


def stopped_record(summary: dict, status: str, error: str) -> dict:
    """``summary.json``'s ``final`` when the method stopped before a measurement."""
    return {"status": status, "error": error, "interactions": len(summary["interactions"])}
