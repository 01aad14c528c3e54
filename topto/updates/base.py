"""The step-2 update interface: what the runs made so far change in the problem.

After a run with violations, the method (:mod:`topto.method`) asks the update for a
:class:`Change`, given the problem the run's trajectory was learnt on and the
**whole history** of runs (every trajectory, measurement, violation and mark so
far, the newest last). A change marks grid states infeasible, replaces the
constraint set (rows linear in s̈ and ṡ², e.g. learnt torque rows), or both; the
learner then relearns on the changed problem from its saved state.

The marking strategies of the paper and after it (:mod:`topto.updates.marking`)
are the family of updates that look at the newest run only.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from topto.core.constraints import ConstraintSet
from topto.core.measurement import Measurement
from topto.core.path import Path
from topto.core.problem import PhaseProblem
from topto.core.trajectory import Trajectory
from topto.learners.base import LearnResult
from topto.robots.robot import Robot
from topto.updates.violations import Violations

__all__ = ["Run", "Change", "Update", "UpdateContext", "clean_streak"]


@dataclass(frozen=True, eq=False)
class Run:
    """One run on the plant: the trajectory, what was measured, and what it changed.

    Attributes:
        k: Run number (0: the step-1 trajectory).
        learned: The learning result the trajectory came from.
        trajectory: The executed trajectory.
        measurement: What the plant measured.
        violations: The measurement mapped to the grid.
        marked: States this run's update marked, boolean ``(N, M)`` (all False if none).
        plant_s: Wall time of the execution [s].
        verification: A repeat of the previous run's trajectory (``--verify``).
        fault: Why the plant stopped or tripped during the run (None: it ran to the end).
        stopped: The plant stopped the run at the fault (else it tripped, and the trip's
            samples count as violations).
    """

    k: int
    learned: LearnResult
    trajectory: Trajectory
    measurement: Measurement
    violations: Violations
    marked: np.ndarray
    plant_s: float
    verification: bool = False
    fault: str | None = None
    stopped: bool = False

    @property
    def clean(self) -> bool:
        """Ran to the end with no sample over a limit."""
        return self.violations.count == 0 and self.fault is None

    def with_marked(self, marked: np.ndarray) -> "Run":
        """The same run with the states its update marked."""
        return Run(self.k, self.learned, self.trajectory, self.measurement, self.violations,
                   np.asarray(marked, dtype=bool), self.plant_s, self.verification, self.fault, self.stopped)


def clean_streak(runs: Sequence[Run]) -> int:
    """Clean runs in a row at the end of ``runs``, of one trajectory: its first run and the
    verifications after it. A relearn breaks the streak, and so does an improvement after a
    clean run (a new trajectory whose first run starts a streak of its own)."""
    count = 0
    for run in reversed(runs):
        if not run.clean:
            break
        count += 1
        if not run.verification:
            break
    return count


@dataclass(frozen=True, eq=False)
class Change:
    """What an update changes in the problem.

    Attributes:
        marks: States to make infeasible, boolean ``(N, M)``, or None.
        constraints: A constraint set replacing the problem's (its rows are discretised
            again on the same grid, :func:`~topto.core.problem.problem_on`; marks made so far
            are kept), or None.
    """

    marks: np.ndarray | None = None
    constraints: ConstraintSet | None = None


@dataclass(frozen=True, eq=False)
class UpdateContext:
    """What the plan knows that an update may need (given once, before step 2).

    Attributes:
        robot: The robot (its nominal model: ``robot.model``).
        path: The path.
        velocity, acceleration: Per-joint limits [rad/s], [rad/s²].
        torque: Per-joint torque a run is judged against [N·m]: the limit less ``--torque-margin``.
        jerk: Per-joint jerk limits [rad/s³] every run is kept within (None: none); an update that
            plans its own time laws plans them within (:func:`~topto.core.jerk.jerk_limited`).
        boundary: ṡ at s = 0 and s = 1 [1/s] every time law has (``--start-velocity``,
            ``--end-velocity``; :attr:`~topto.core.problem.PhaseProblem.boundary`).
    """

    robot: Robot
    path: Path
    velocity: np.ndarray
    acceleration: np.ndarray
    torque: np.ndarray
    jerk: np.ndarray | None = None
    boundary: tuple[float, float] = (0.0, 0.0)


class Update(abc.ABC):
    """Step 2's update: from the runs made so far to a change of the problem."""

    #: Registry name.
    name: str = "update"
    #: The trajectories after this update's changes are the continuous time-optimal solve on the
    #: changed constraints (:func:`~topto.core.topp.time_optimal`), not the grid's time law.
    continuous: bool = False

    def prepare(self, context: UpdateContext) -> None:
        """Called once before step 2 with the plan's robot, path and limits (default: nothing)."""

    def improve(self, problem: PhaseProblem, history: Sequence[Run]) -> Change | None:
        """After a clean run ``history[-1]``: a change predicted to make a faster trajectory,
        or None to end with this run (default: end)."""
        return None

    @abc.abstractmethod
    def update(self, problem: PhaseProblem, history: Sequence[Run]) -> Change:
        """The change to make after the newest run ``history[-1]``, which exceeded a limit.

        Args:
            problem: The problem the newest run's trajectory was learnt on.
            history: Every run so far, oldest first (step 1's run is ``history[0]``).
        """

    def params(self) -> dict:
        """JSON-ready parameters, written to ``summary.json``."""
        return {}
