"""Step 2's marking: from a measurement to the grid states to make infeasible.

A plant's measurement is mapped to the grid by time: each sample lies in one
segment of the executed trajectory (between columns i and i+1, entered at the
velocity index ``path[i]``). :func:`find_violations` does that mapping once; a
:class:`MarkingStrategy` then decides which states to mark. ``paper`` is the
rule of the paper (Sec. IV-B): the state of every segment with a sample over a
torque limit on any joint.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from topto.core.arrays import frozen_array
from topto.core.checks import check_number
from topto.core.measurement import Measurement
from topto.core.problem import PhaseProblem
from topto.core.trajectory import Trajectory

__all__ = ["Violations", "find_violations", "MarkingStrategy", "PaperMarking", "ColumnMarking", "ScaledMarking",
           "TransitionMarking"]


@dataclass(frozen=True, eq=False)
class Violations:
    """Where a measurement exceeds the torque limits.

    Attributes:
        ratio: ``|τ| / τ_limit`` of every sample, shape ``(K, dof)`` [-].
        over: Samples over a limit on any joint, shape ``(K,)``.
        segment: Grid segment of every sample, shape ``(K,)``.
    """

    ratio: np.ndarray
    over: np.ndarray
    segment: np.ndarray

    def __post_init__(self):
        ratio = frozen_array(self.ratio, "ratio", ndim=2)
        k = ratio.shape[0]
        object.__setattr__(self, "ratio", ratio)
        object.__setattr__(self, "over", frozen_array(self.over, "over", shape=(k,), dtype=bool))
        object.__setattr__(self, "segment", frozen_array(self.segment, "segment", shape=(k,),
                                                         dtype=np.int64))

    @property
    def count(self) -> int:
        """Samples over a limit on any joint."""
        return int(np.count_nonzero(self.over))

    @property
    def peak_ratio(self) -> np.ndarray:
        """Peak ``|τ| / τ_limit`` per joint, shape ``(dof,)`` [-]."""
        return self.ratio.max(axis=0)

    @property
    def segments(self) -> np.ndarray:
        """Distinct segments with a sample over a limit, increasing."""
        return np.unique(self.segment[self.over])


def find_violations(trajectory: Trajectory, measurement: Measurement, torque_limit, *, margin: float = 0.0,
                    window: int = 1) -> Violations:
    """Map every measured sample to its grid segment and compare it with the limits.

    Args:
        trajectory: The trajectory that was executed (its clock starts at 0).
        measurement: What the plant measured, at any sample times.
        torque_limit: Per-joint torque limit [N·m].
        margin: A sample is over when its torque passes ``(1 − margin)`` × the limit: the
            final trajectory then keeps that fraction of the limit in hand against the
            sensor's noise [-].
        window: Odd number of samples of a centred running median of |τ| per joint taken
            before the comparison (1: none). 3 ignores a single-sample spike (noise) and
            keeps any excursion of 2 samples or more; it can also hide a real 1-sample peak.

    ``ratio`` (and so the peaks reported) is always the raw ``|τ| / τ_limit``.
    """
    ratio = np.abs(measurement.tau) / np.asarray(torque_limit, dtype=float)
    judged = ratio
    if window > 1:
        from scipy.ndimage import median_filter

        judged = median_filter(ratio, size=(window, 1), mode="nearest")
    return Violations(ratio=ratio, over=np.any(judged > 1.0 - margin, axis=1),
                      segment=trajectory.segment_at(measurement.t))


class MarkingStrategy(abc.ABC):
    """Chooses the states to mark infeasible after a run with violations."""

    #: Registry name.
    name: str = "marking"

    @abc.abstractmethod
    def mark(self, problem: PhaseProblem, path: np.ndarray, violations: Violations) -> np.ndarray:
        """States to mark, a boolean array of the grid's shape ``(N, M)``.

        Args:
            problem: The problem the executed trajectory was learnt on.
            path: Velocity index of the executed trajectory at each column, shape ``(N,)``.
            violations: The measurement mapped to the grid.
        """

    def params(self) -> dict:
        """JSON-ready parameters, written to ``summary.json``."""
        return {}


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
        for i, r in zip(columns, ratio):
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
