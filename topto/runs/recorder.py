"""The recorder: an observer of the method that writes the run directory as it goes.

Each run's folder is committed whole (every file, or none after a crash) before
the method goes on, and ``summary.json`` is rewritten after each one, so what was
measured is never lost. The layout is in :mod:`topto.runs.layout`.
"""

from __future__ import annotations

import os
from typing import Callable

import numpy as np

from topto.core.files import atomic_write, write_csv, write_json
from topto.core.problem import PhaseProblem
from topto.core.safety import check_sample_count
from topto.learners.base import LearnResult
from topto.method import Observer, Outcome
from topto.runs.checkpoint import (LEARNED_FILE, RECORD_FILE, RUN_FILE, STATE_FILE, STEP1_FILE, InteractionWriter,
                                   save_learned, save_state, write_run_arrays)
from topto.runs.layout import trajectory_columns
from topto.runs.summary import final_record, run_record, step1_execution, step1_record, stopped_record
from topto.updates.base import Run

__all__ = ["Recorder"]


class Recorder(Observer):
    """Writes what the method does into the run directory ``out``.

    Args:
        out: The run directory.
        summary: ``summary.json`` as built so far (configuration, step 1); kept up to date.
        robot: The robot (joint names, URDF).
        problem: Step 1's problem (grid).
        path: The geometric path.
        constraints: Step 1's constraint set (for the maximum-velocity curve).
        learner: The learner (it encodes its own state into the checkpoints).
        digest: The problem's fingerprint, written into each checkpoint.
        control_period: Period of the ``trajectory.csv`` files [s].
        limits: Per-joint ``velocity``, ``acceleration`` and ``torque`` limits.
        on_interaction: ``on_interaction(record)`` after each run.
        say: ``say(message)`` as each stage starts.
    """

    def __init__(self, out: str, summary: dict, robot, problem: PhaseProblem, path, constraints, learner, digest: str,
                 control_period: float, limits: dict, on_interaction: Callable[[dict], None] | None = None,
                 say: Callable[[str], None] | None = None, step1_saved: bool = False):
        self.out, self.summary, self.robot, self.problem = out, summary, robot, problem
        self.path, self.constraints, self.digest, self.period = path, constraints, digest, control_period
        self.learner = learner
        self.limits = limits
        self.on_interaction = on_interaction or (lambda record: None)
        self._say = say or (lambda message: None)
        self.step1_saved = step1_saved
        #: Run 0 when an earlier session made it (its record is step 1's ``execution``).
        self.first_run: Run | None = None

    def say(self, message: str) -> None:
        self._say(message)

    def file(self, name: str) -> str:
        return os.path.join(self.out, name)

    def write_summary(self) -> None:
        write_json(self.file("summary.json"), self.summary)

    def learned_step1(self, learned: LearnResult) -> None:
        """Step 1's checkpoint (once) and its files: path, MVC, learning history, trajectory, URDF."""
        if not self.step1_saved:
            save_learned(self.file(STEP1_FILE), learned, self.digest, self.learner)
            self.step1_saved = True
        names, grid = self.robot.joint_names, self.problem.grid
        q, dq, ddq = self.path.derivatives(grid.s)
        write_csv(self.file("path.csv"), [("s", grid.s), ("q", q), ("dq", dq), ("ddq", ddq)], names)
        # For the figures: the maximum-velocity curve and step 1's successful episodes.
        write_csv(self.file("mvc.csv"), [("s", grid.s), ("sd", self.constraints.mvc(grid.s))], names)
        history = np.asarray(learned.history, dtype=float).reshape(-1, 2)
        write_csv(self.file("learning_history.csv"), [("episode", history[:, 0]), ("T", history[:, 1])], names)
        trajectory = learned.trajectory(self.problem, self.path)
        check_sample_count(trajectory, self.robot.dof, self.period)      # tiny limits: refuse before sampling
        sample = trajectory.sample(self.period)
        self.summary["step1"] = step1_record(learned, sample, self.limits)
        if self.first_run is not None:                  # run 0 was made by an earlier session
            self.summary["step1"]["execution"] = step1_execution(self.first_run, names,
                                                                 self.summary.get("plant_info"))
        write_csv(self.file("trajectory.csv"), trajectory_columns(sample), names)
        atomic_write(self.file("robot.urdf"), self.robot.urdf_xml)
        self.write_summary()

    def restore(self, runs: list[Run]) -> None:
        """Take the complete runs of an earlier session as this session's own (``summary.json``
        is written with step 1, which the method reports next)."""
        self.summary["interactions"] = [run_record(run) for run in runs]
        self.first_run = runs[0]

    def run_finished(self, run: Run) -> None:
        """Commit the run's folder (all its files, or none after a crash), then the summary."""
        names, measurement = self.robot.joint_names, run.measurement
        writer = InteractionWriter(self.out, run.k)
        write_csv(writer.path("trajectory.csv"), trajectory_columns(run.trajectory.sample(self.period)), names)
        reference = run.trajectory.at(measurement.t)
        write_csv(writer.path("measurement.csv"),
                  [("t", measurement.t), ("segment", reference.segment), ("q", measurement.q),
                   ("tau", measurement.tau), ("error", reference.q - measurement.q)], names)
        self._write_marks(writer.path, run)
        save_learned(writer.path(LEARNED_FILE), run.learned, self.digest, keep_state=False)
        save_state(writer.path(STATE_FILE), run.learned, self.digest, self.learner)
        record = run_record(run)
        write_json(writer.path(RECORD_FILE), record)
        folder = writer.commit()
        if run.k > 0:     # relearning continues from the newest state only
            stale = os.path.join(os.path.dirname(folder), f"{run.k - 1:03d}", STATE_FILE)
            if os.path.exists(stale):
                os.unlink(stale)
        self.summary["interactions"].append(record)
        if run.k == 0:
            self.summary["step1"]["execution"] = step1_execution(run, names, self.summary.get("plant_info"))
            write_csv(self.file("measurement_step1.csv"),
                      [("t", measurement.t), ("q", measurement.q), ("tau", measurement.tau)], names)
        self.write_summary()
        self.on_interaction(record)

    def run_updated(self, run: Run) -> None:
        """Rewrite a complete run's marks (made on resume after its update failed); each file atomically."""
        folder = os.path.join(self.out, "interactions", f"{run.k:03d}")
        self._write_marks(lambda name: os.path.join(folder, name), run)
        self.summary["interactions"][run.k] = run_record(run)

    def _write_marks(self, where, run: Run) -> None:
        """``marked.csv`` (for people) and ``run.npz`` (exact, for --resume)."""
        i, j = np.nonzero(run.marked)
        grid = self.problem.grid
        write_csv(where("marked.csv"), [("i", i), ("j", j), ("s", grid.s[i]), ("sd", grid.sd[j])],
                  self.robot.joint_names)
        write_run_arrays(where(RUN_FILE), run.measurement, run.violations, run.marked)

    def finished(self, outcome: Outcome) -> None:
        """``summary.json``'s ``final``: how the method ended (after a run, or before one measured anything)."""
        if outcome.run is not None:
            self.summary["final"] = final_record(self.summary, outcome.run, outcome.problem, outcome.status,
                                                 outcome.note)
        else:
            note = outcome.note or ""
            if outcome.status == "refused" and not outcome.runs:      # step 1's trajectory was refused
                self.summary["step1"]["execution"] = {"executed": False, "refused": note.split(": ", 1)[-1]}
            self.summary["final"] = stopped_record(self.summary, outcome.status, note)
        self.write_summary()

    def interrupted(self) -> None:
        """Ctrl-C: every complete run is on disk already; say so in the summary."""
        self.summary["final"] = {"status": "interrupted", "interactions": len(self.summary["interactions"]),
                                 "error": "interrupted by the user (Ctrl-C)"}
        self.write_summary()
