"""A measurement mapped to the grid: which samples went over a torque limit, in which segment.

A plant's measurement is mapped to the grid by time: each sample lies in one
segment of the executed trajectory (between columns i and i+1, entered at the
velocity index ``path[i]``). :func:`find_violations` does that mapping once; the
step-2 updates (:mod:`topto.updates`) then decide what to change in the problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topto.core.arrays import frozen_array
from topto.core.measurement import Measurement
from topto.core.trajectory import Trajectory

__all__ = ["Violations", "find_violations"]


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
