"""The two-step method (DESIGN.md §2), top to bottom, with no file I/O.

1. **Step 1**: learn the time-optimal trajectory on the grid, kinematic constraints only (with
   boundary velocities, which a grid path from rest to rest cannot have, the continuous solve on
   the same constraints).
2. **Step 2**: run it on the plant, map the measured torques to the grid, let the update
   change the problem where a limit was exceeded, relearn from the learner's own state;
   repeat until a run is clean (and ``verify`` clean repeats) or ``max_runs`` runs were made.

The method talks to the outside through an :class:`Observer` (the run directory's recorder,
:mod:`topto.runs`). Resuming is the same method given the runs already made (``history``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from topto.core.errors import (
    ConfigError,
    InfeasiblePath,
    LearningError,
    MeasurementPending,
    PlantError,
    ToptoError,
    first_line,
)
from topto.core.path import Path
from topto.core.problem import PhaseProblem
from topto.core.safety import SafetyError
from topto.learners.base import Learner, LearnResult
from topto.plants.base import Plant
from topto.updates.base import Run, Update, clean_streak
from topto.updates.violations import Violations, find_violations

__all__ = ["Method", "Outcome", "Observer", "Stop"]


class Observer:
    """What the method reports as it goes (every method is a no-op here)."""

    def learned_step1(self, learned: LearnResult) -> None:
        """Step 1's result, before anything runs on the plant."""

    def run_finished(self, run: Run) -> None:
        """A run measured and updated (its marks made): keep it whatever follows."""

    def run_updated(self, run: Run) -> None:
        """An earlier session's newest run, updated now (that session could not)."""

    def say(self, message: str) -> None:
        """A stage starts (for a progress display)."""


@dataclass
class Outcome:
    """How the method ended: ``status`` (``violation-free``, ``max-interactions``, …), every run, the problem,
    the error to raise (None: it ended as it should), the run the ending is about (None: the last attempt
    measured nothing) and ``note``, what the record says about it."""

    status: str
    runs: list[Run]
    problem: PhaseProblem
    error: ToptoError | None = None
    run: Run | None = None
    note: str | None = None


class Stop(Exception):
    """Ends the method early: the fields of its :class:`Outcome`."""

    def __init__(self, status: str, error: ToptoError | None, run: Run | None = None, note: str | None = None):
        super().__init__(str(error))
        self.status, self.error, self.run, self.note = status, error, run, note


@dataclass
class Method:
    """The two-step method on one path, one learner, one plant and one update.

    Attributes:
        problem: The grid problem of step 1 (kinematic constraints).
        learner: Learns on the problem; relearns from its own state.
        path: The geometric path the trajectories follow.
        plant: Executes trajectories (inside the safety gate and the torque trip).
        update: Step 2's update, given every run so far.
        torque_limit: Per-joint limits the measurements are judged against [N·m].
        max_runs: Most runs on the plant, the step-1 run included.
        verify: Clean repeats of a clean trajectory before the method ends.
        margin, window: Judging of the samples (:func:`~topto.updates.violations.find_violations`).
        go_on_after_trip: A torque trip is a violation to learn from (else the method stops).
        progress: ``progress(episodes_done, episode_cap)`` while learning.
        jerk: Per-joint jerk limits [rad/s³] every run keeps (None: none), ``LearnResult.jerk_limited``.
    """

    problem: PhaseProblem
    learner: Learner
    path: Path
    plant: Plant
    update: Update
    torque_limit: np.ndarray
    max_runs: int
    verify: int = 0
    margin: float = 0.0
    window: int = 1
    go_on_after_trip: bool = False
    progress: Callable[[int, int], None] | None = None
    observer: Observer = field(default_factory=Observer)
    jerk: np.ndarray | None = None
    _update_s: float = field(default=0.0, init=False, repr=False)     # the update's time, counted in the relearn

    def run(self, step1: LearnResult | None = None, history: Sequence[Run] = ()) -> Outcome:
        """Both steps; ``step1`` and ``history``: what earlier sessions did (resume)."""
        say = self.observer.say
        if step1 is None and self.problem.moving_ends:
            say("step 1: the continuous solve on the kinematic limits between ṡ = %g and %g /s" % self.problem.boundary)
            step1 = LearnResult.between_boundaries(self.problem, self.path, self.learner.name)
        elif step1 is None:
            say(f"learning with {self.learner.name}")
            step1 = self.learner.learn(self.problem, progress=self.progress)
        self.observer.learned_step1(step1)
        runs, problem = list(history), self.problem
        try:
            for i, earlier in enumerate(runs[:-1]):     # the problem as the earlier runs left it
                problem = self._replayed(problem, runs[:i + 1], runs[i + 1]).with_marked(earlier.marked)
            self._update_s = 0.0
            learned, verifying, problem = self._first(runs, problem, step1)
            while True:
                if learned is None:          # the newest run's update: relearn on the changed problem
                    problem = problem.with_marked(runs[-1].marked)
                    say(f"relearning after run {runs[-1].k} ({int(runs[-1].marked.sum())} states marked)")
                    learned = self._relearn(problem, runs[-1])
                k = len(runs)
                say(f"run {k} on plant {self.plant.name}")
                run = self._execute(k, learned, verifying, problem)
                clean = clean_streak(runs + [run])
                last, improved, stop = clean > self.verify or k + 1 >= self.max_runs, None, None
                try:                         # the run is kept whatever its update does
                    if run.clean and not verifying and k + 1 < self.max_runs:
                        improved = self._improve(problem, runs + [run])
                    if improved is not None:
                        problem, clean, last = improved, 0, False
                    elif not run.stopped and not last and not run.clean:
                        run, problem = self._update(problem, runs, run)
                except Stop as failed:
                    stop = failed
                runs.append(run)
                self.observer.run_finished(run)
                if stop is not None:
                    raise stop
                if run.stopped:
                    raise Stop("plant-failed", PlantError(f"run {k} on plant '{self.plant.name}' failed: "
                                                          f"{run.fault}"), run, run.fault)
                if last:
                    return Outcome("violation-free" if clean > self.verify else "max-interactions", runs, problem,
                                   run=run)
                learned, verifying = (run.learned, True) if clean else (None, False)
                if improved is not None:
                    say(f"run {k} was clean; update '{self.update.name}' expects a faster trajectory")
                elif clean:
                    say(f"verifying the trajectory of run {k - clean + 1} ({clean} of {self.verify + 1} clean)")
        except Stop as stop:
            return Outcome(stop.status, runs, problem, stop.error, stop.run, stop.note)

    def _first(self, runs: list[Run], problem: PhaseProblem, step1: LearnResult):
        """What to run first: step 1's trajectory, or the decision after the newest earlier run."""
        if not runs:
            return step1, False, problem
        newest, k = runs[-1], runs[-1].k
        self.observer.say(f"resuming after run {k} ({len(runs)} complete run(s) read back)")
        if newest.stopped:           # the plant stopped it: run that trajectory again, if the cap allows
            if k + 1 >= self.max_runs:
                raise Stop("plant-failed", PlantError(f"run {k} on plant '{self.plant.name}' failed: "
                                                      f"{newest.fault} (and it was the last of "
                                                      f"--max-interactions {self.max_runs})"), newest, newest.fault)
            self.observer.say(f"run {k} was stopped by the plant ({newest.fault}); running its trajectory again")
            return newest.learned, False, problem
        if newest.clean and not newest.verification and k + 1 < self.max_runs:
            improved = self._improve(problem, runs)
            if improved is not None:
                return None, False, improved
        clean = clean_streak(runs)
        if clean > self.verify or k + 1 >= self.max_runs:
            raise Stop("violation-free" if clean > self.verify else "max-interactions", None, newest)
        if newest.clean:
            return newest.learned, True, problem
        if newest.marked.any():
            return None, False, self._replayed(problem, runs)
        runs[-1], problem = self._update(problem, runs[:-1], newest)   # that session could not update: again
        self.observer.run_updated(runs[-1])
        return None, False, problem

    def _replayed(self, problem: PhaseProblem, runs: Sequence[Run], following: Run | None = None) -> PhaseProblem:
        """``problem`` with the constraint rows the update chose after ``runs[-1]`` (its marks are on
        record): an update is a function of the history, so asking it again rebuilds its change.
        A clean run was followed by an improvement when ``following`` is a new trajectory (no repeat)."""
        if runs[-1].stopped:
            return problem
        if runs[-1].clean:
            improving = following is not None and not following.verification
            return (self._improve(problem, list(runs)) or problem) if improving else problem
        return self._with(problem, self._change(problem, list(runs)).constraints)

    def _improve(self, problem: PhaseProblem, history: list[Run]) -> PhaseProblem | None:
        """The problem with the update's improvement after the clean run ``history[-1]`` (None: none)."""
        change = self._change(problem, history, clean=True)
        if change is None or change.constraints is None:
            self._update_s = 0.0              # no relearn follows: its time is no relearn's
            return None
        return self._with(problem, change.constraints)

    def _change(self, problem: PhaseProblem, history: list[Run], clean: bool = False):
        t0 = time.perf_counter()
        try:
            return (self.update.improve if clean else self.update.update)(problem, history)
        except InfeasiblePath as exc:
            raise Stop("infeasible", exc, history[-1], str(exc)) from None
        except ToptoError as exc:
            raise Stop("marking-failed", ConfigError(str(exc)), history[-1], str(exc)) from None
        finally:
            self._update_s += time.perf_counter() - t0

    def _execute(self, k: int, learned: LearnResult, verifying: bool, problem: PhaseProblem) -> Run:
        """Run ``learned``'s trajectory on the plant (within the jerk limits and ``problem``'s rows) and judge it."""
        try:                            # itself without a jerk limit
            learned = learned.jerk_limited(self.problem, self.path, self.jerk, problem.constraints,
                                           self.update.continuous)
            trajectory = learned.trajectory(self.problem, self.path)
        except (ToptoError, ValueError) as exc:
            raise Stop("relearn-failed", LearningError(f"run {k}: {first_line(exc)}"), None, first_line(exc)) from None
        t0 = time.perf_counter()
        fault: PlantError | None = None
        try:
            measurement = self.plant.execute(trajectory)
        except SafetyError as exc:
            raise Stop("refused", SafetyError(f"run {k} refused: {exc}"), None, f"run {k} refused: {exc}") from None
        except MeasurementPending as exc:
            raise Stop("awaiting-measurement", MeasurementPending(f"run {k}: {exc}"), None, f"run {k}: {exc}") from None
        except PlantError as exc:
            if exc.measurement is None or exc.measurement.dof != self.torque_limit.size:
                raise self._failed(k, str(exc)) from None
            measurement, fault = exc.measurement, exc
        except (ToptoError, ValueError, ArithmeticError, RuntimeError) as exc:
            raise self._failed(k, first_line(exc)) from None
        plant_s = time.perf_counter() - t0
        violations = find_violations(trajectory, measurement, self.torque_limit, margin=self.margin, window=self.window)
        goes_on = fault is not None and fault.kind == "over-torque" and self.go_on_after_trip
        if goes_on:     # the trip's sample is a violation, even if its reading (noise, bias) is under the limit
            violations = Violations(violations.ratio, np.r_[violations.over[:-1], True], violations.segment)
        return Run(k, learned, trajectory, measurement, violations, np.zeros(self.problem.grid.shape, bool),
                   plant_s, verifying, None if fault is None else str(fault), fault is not None and not goes_on)

    def _failed(self, k: int, why: str) -> Stop:
        return Stop("plant-failed", PlantError(f"run {k} on plant '{self.plant.name}' failed: {why}"), None,
                    f"run {k}: {why}")

    def _update(self, problem: PhaseProblem, earlier: list[Run], run: Run) -> tuple[Run, PhaseProblem]:
        """The update's change after ``run``, checked: ``run`` with its marks (never in the start or
        goal column) and the problem with the new constraints, if any (the marks are applied on relearning)."""
        change = self._change(problem, [*earlier, run])
        problem = self._with(problem, change.constraints)
        marks = np.zeros(problem.grid.shape, bool) if change.marks is None else np.asarray(change.marks)
        if marks.shape != problem.grid.shape or marks.dtype != bool:
            why = (f"update '{self.update.name}' returned a {marks.dtype} array of shape {marks.shape}, "
                   f"not a boolean mask of the grid {problem.grid.shape}")
            raise Stop("marking-failed", ConfigError(why), run, why)
        marks = marks & ~problem.marked
        marks[0, :] = marks[-1, :] = False
        if not marks.any() and change.constraints is None:
            raise Stop("marking-stuck", LearningError(
                f"run {run.k} exceeded the torque limits but update '{self.update.name}' marked no new state"), run)
        return run.with_marked(marks), problem

    def _with(self, problem: PhaseProblem, constraints) -> PhaseProblem:
        """``problem`` with an update's new rows (a continuous update's are solved, not learnt on the grid)."""
        return problem.with_rows(constraints) if self.update.continuous else problem.with_constraints(constraints)

    def _relearn(self, problem: PhaseProblem, failed: Run) -> LearnResult:
        """Learn again on the changed problem from the learner's state; after a continuous update, the
        continuous solve on its rows (the grid's ṡ rows can miss a passage the solve finds)."""
        try:
            if self.update.continuous:
                learned = dataclasses.replace(failed.learned, status="solved", episodes=0, learn_s=0.0, successes=0,
                                              first_success_episode=None, first_success_s=None, stall_resets=0,
                                              history=np.zeros((0, 2)), window=0.0)
                learned = learned.refined(problem, self.path)
            else:
                learned = self.learner.learn(problem, state=failed.learned.state, progress=self.progress)
            learned = dataclasses.replace(learned, learn_s=learned.learn_s + self._update_s)
            self._update_s = 0.0
            learned.trajectory(problem, self.path)
        except (ToptoError, ValueError) as exc:
            raise Stop("relearn-failed", LearningError(f"relearning after run {failed.k}: {first_line(exc)}"),
                       failed, first_line(exc)) from None
        return learned
