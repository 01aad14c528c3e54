"""What a plant returns after executing a trajectory."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from topto.core.arrays import frozen_array

__all__ = ["Measurement"]


@dataclass(frozen=True, eq=False)
class Measurement:
    """Measured samples of one execution.

    Attributes:
        t: Sample times, shape ``(K,)`` [s], strictly increasing.
        q: Measured joint positions, shape ``(K, dof)`` [rad].
        tau: Measured joint torques, shape ``(K, dof)`` [N·m].
        info: Plant-specific extras (JSON-ready), e.g. tracking errors.
    """

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        t = frozen_array(self.t, "t", ndim=1)
        if t.size == 0:
            raise ValueError("a measurement needs at least one sample")
        if np.any(np.diff(t) <= 0):
            raise ValueError("measurement times must be strictly increasing")
        q = frozen_array(self.q, "q", shape=(t.size, None))
        tau = frozen_array(self.tau, "tau", shape=q.shape)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "tau", tau)

    @property
    def dof(self) -> int:
        return self.q.shape[1]

    def coverage_problem(self, duration: float, control_period: float, max_gap: float | None = None) -> str | None:
        """Why these samples do not observe a run of ``duration`` [s], or None.

        They must start at t ≥ 0 within one ``control_period`` of 0, reach the end
        within half a sample step, and leave no gap longer than ``max_gap`` (default
        5 control periods): a violation there would go unseen.
        """
        max_gap = 5 * control_period if max_gap is None else max_gap
        t = self.t
        step = (t[-1] - t[0]) / max(t.size - 1, 1)
        if t[0] < -1e-9 or t[0] > control_period * (1 + 1e-9) or t[-1] < duration - 0.5 * step - 1e-9:
            return f"the measurement covers t = {t[0]:.4g}…{t[-1]:.4g} s, the trajectory lasts {duration:.4g} s"
        gaps = np.diff(t)
        if gaps.size and gaps.max() > max_gap * (1 + 1e-9):
            k = int(np.argmax(gaps))
            return (f"the measurement has no sample for {gaps[k]:.4g} s after t = {t[k]:.4g} s "
                    f"(the plant's longest gap is {max_gap:g} s)")
        return None

    def peak_ratio(self, torque_limit) -> np.ndarray:
        """Peak ``|τ| / τ_limit`` per joint, shape ``(dof,)`` [-]."""
        return np.max(np.abs(self.tau), axis=0) / np.asarray(torque_limit, dtype=float)
