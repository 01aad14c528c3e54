"""A joint-space path as an interpolating spline of q over s."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import make_interp_spline

from topto.core.path import Path, PathDerivatives, check_s

__all__ = ["SplinePath"]


class SplinePath(Path):
    """q(s) interpolating joint samples ``q[k]`` at parameters ``s[k]``.

    The spline degree is 5 when there are at least 6 samples (q'' is then C³, so the
    constraint rows vary smoothly along s), else the highest the samples allow.

    Args:
        s: Increasing parameters from 0 to 1, shape ``(K,)`` [-].
        q: Joint positions, shape ``(K, dof)`` [rad].
        joint_names: One name per column of ``q``.
        name: Registry name for reports.
        degree: Spline degree (≤ K − 1).
    """

    #: The waypoint file the path was read from (absolute), or None.
    source: str | None = None

    def __init__(self, s, q, joint_names, name: str = "spline", degree: int = 5):
        s = np.asarray(s, dtype=float)
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or s.ndim != 1 or q.shape[0] != s.size:
            raise ValueError("spline path needs s of shape (K,) and q of shape (K, dof)")
        k = min(degree, s.size - 1)
        self._spline = make_interp_spline(s, q, k=k)
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2) if k >= 2 else None
        self.dof = q.shape[1]
        self.joint_names = tuple(joint_names)
        self.name = name
        self.knots_s = s
        self.knots_q = q

    def derivatives(self, s) -> PathDerivatives:
        s = check_s(s)
        q = self._spline(s)
        dq = self._d1(s)
        ddq = self._d2(s) if self._d2 is not None else np.zeros_like(q)
        return PathDerivatives(q, dq, ddq)
