"""Marking strategies: the step-2 updates that make grid states infeasible.

A :class:`MarkingStrategy` is the family of :class:`~topto.updates.base.Update`
that looks at the newest run only: from its violations (the measurement mapped to
the grid, :mod:`topto.updates.violations`) it decides which states to mark.
``paper`` is the rule of the paper (Sec. IV-B): the state of every segment with a
sample over a torque limit on any joint.
"""

from __future__ import annotations

import abc
from typing import Sequence

import numpy as np

from topto.core.checks import check_number
from topto.core.problem import PhaseProblem
from topto.updates.base import Change, Run, Update
from topto.updates.violations import Violations

__all__ = ["MarkingStrategy", "PaperMarking", "ColumnMarking", "ScaledMarking",
           "TransitionMarking"]


class MarkingStrategy(Update):
    """Chooses the states to mark infeasible from the newest run's violations."""

    #: Registry name.
    name: str = "marking"

    def update(self, problem: PhaseProblem, history: Sequence[Run]) -> Change:
        """Mark what :meth:`mark` says for the newest run."""
        run = history[-1]
        return Change(marks=self.mark(problem, run.learned.path, run.violations))

    @abc.abstractmethod
    def mark(self, problem: PhaseProblem, path: np.ndarray, violations: Violations) -> np.ndarray:
        """States to mark, a boolean array of the grid's shape ``(N, M)``.

        Args:
            problem: The problem the executed trajectory was learnt on.
            path: Velocity index of the executed trajectory at each column, shape ``(N,)``.
            violations: The measurement mapped to the grid.
        """



def segment_states(problem: PhaseProblem, path: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """The state each segment starts from, as a grid mask.

    Segment 0 starts at (0, 0), which cannot be excluded (every trajectory starts
    there): its end state (1, path[1]) is marked instead.
    """
    marks = np.zeros(problem.grid.shape, dtype=bool)
    columns = np.asarray(segments, dtype=np.int64)
    columns = np.where(columns == 0, 1, columns)
    marks[columns, np.asarray(path)[columns]] = True
    return marks


class PaperMarking(MarkingStrategy):
    """The paper's rule: mark the state of each segment with a sample over a limit."""

    name = "paper"

    def mark(self, problem, path, violations):
        return segment_states(problem, path, violations.segments)


def _violating_columns(problem: PhaseProblem, violations: Violations) -> tuple[np.ndarray, np.ndarray]:
    """``(columns, ratio)``: each column whose segment has a sample over a limit (segment 0's
    is column 1: (0, 0) cannot be excluded), and the segment's peak |τ| / τ_limit there."""
    over = violations.over
    segments = violations.segment[over]
    peaks = violations.ratio[over].max(axis=1)
    columns = np.where(segments == 0, 1, segments)
    unique = np.unique(columns)
    ratio = np.zeros(problem.grid.n)
    np.maximum.at(ratio, columns, peaks)
    return unique, ratio[unique]


class ColumnMarking(MarkingStrategy):
    """Mark the state of each violating segment and every faster state of its column.

    A learner that, like TOPTO-SARSA, takes the highest pseudo-velocity it may would
    otherwise try the state just above the one marked, which is as likely to be over:
    this caps the column at the velocity that was measured over a limit.
    """

    name = "column"

    def mark(self, problem, path, violations):
        marks = np.zeros(problem.grid.shape, dtype=bool)
        columns, _ = _violating_columns(problem, violations)
        rows = np.arange(problem.grid.m)
        for i in columns:
            marks[i] = rows >= path[i]
        return marks


class ScaledMarking(MarkingStrategy):
    """Cap each violating column's velocity where the measured excess says it must drop.

    Along a fixed path, scaling a time law's velocity by k scales s̈ and the velocity-
    dependent torques by k² (q̈ = q′ s̈ + q″ ṡ²), so a segment measured at r = |τ|/τ_limit > 1
    needs about k = 1/√r if those torques dominate: every state of the column faster than
    ``ṡ / √r`` is marked (the state run, at least). Torques that do not scale (gravity,
    Coulomb friction) make the true cap lower, which the next runs then find; the cap never
    marks a state slower than the one measured over by more than that factor.

    Args:
        power: Exponent of the excess, 0.5 by the ṡ² argument (0: ``column``).
    """

    name = "scaled"

    def __init__(self, power: float = 0.5):
        self.power = check_number(power, "power", 0.0, 2.0, where="marking scaled: ")

    def params(self) -> dict:
        return {"power": self.power}

    def mark(self, problem, path, violations):
        marks = np.zeros(problem.grid.shape, dtype=bool)
        columns, ratio = _violating_columns(problem, violations)
        sd = problem.grid.sd
        for i, r in zip(columns, ratio, strict=False):
            cap = sd[path[i]] / max(r, 1.0) ** self.power
            marks[i] = (sd > cap) | (np.arange(sd.size) >= path[i])
        return marks


class TransitionMarking(MarkingStrategy):
    """Mark the state that makes the violating transition gentler, not always its start.

    A segment from (i, j) to (i + 1, j′) has constant s̈ = (ṡ_j′² − ṡ_j²) / 2Δs. When it
    accelerates (j′ > j), marking its end state (i + 1, j′) makes the learner reach a
    lower j′ from the same (i, j): less s̈ in that segment, and (i, j) stays usable.
    When it brakes or cruises, lowering j′ would brake harder, so its start state is
    marked, as the paper does. (Scaling the end velocity by the measured excess was
    tried: on fine grids an accelerating segment climbs one ṡ row, so there is no row
    in between to cap at.)
    """

    name = "transition"

    def mark(self, problem, path, violations):
        segments = violations.segments
        path = np.asarray(path)
        accelerates = (path[segments + 1] > path[segments]) & (segments + 1 < problem.grid.n - 1)
        # Segment i + 1 starts at segment i's end state: segment_states marks it.
        return segment_states(problem, path, np.where(accelerates, segments + 1, segments))
