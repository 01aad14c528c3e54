r"""The time law of a grid path, and its samples at a control period.

Between two grid columns the pseudo-acceleration is constant (paper Sec. III-B):

.. math::
    \ddot s_k = \frac{\dot s_{k+1}^2 - \dot s_k^2}{2\Delta s},\qquad
    \Delta t_k = \frac{2\Delta s}{\dot s_k + \dot s_{k+1}},\qquad
    T = \sum_k \Delta t_k .

Joint motion follows from the path (eqs. 8–9): ``q̇ = q' ṡ``, ``q̈ = q' s̈ + q'' ṡ²``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topto.core.arrays import frozen_array
from topto.core.path import Path

__all__ = ["Trajectory", "TrajectorySample"]


@dataclass(frozen=True, eq=False)
class TrajectorySample:
    """A trajectory sampled at times ``t``.

    Attributes:
        t: Sample times, shape ``(K,)`` [s], from 0, increasing.
        s, sd, sdd: Path parameter [-], pseudo-velocity [1/s], pseudo-acceleration [1/s²].
        q, qd, qdd: Joint positions [rad], velocities [rad/s], accelerations [rad/s²],
            shape ``(K, dof)``.
        segment: Index of the grid segment each sample lies in, shape ``(K,)``
            (the last segment for samples at or after the end).
    """

    t: np.ndarray
    s: np.ndarray
    sd: np.ndarray
    sdd: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    segment: np.ndarray

    def __post_init__(self):
        t = frozen_array(self.t, "t", ndim=1)
        k = t.size
        for name in ("s", "sd", "sdd"):
            object.__setattr__(self, name, frozen_array(getattr(self, name), name, shape=(k,)))
        q = frozen_array(self.q, "q", ndim=2)
        if q.shape[0] != k:
            raise ValueError(f"q has {q.shape[0]} rows for {k} samples")
        for name in ("qd", "qdd"):
            object.__setattr__(self, name, frozen_array(getattr(self, name), name, shape=q.shape))
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "segment",
                           frozen_array(self.segment, "segment", shape=(k,), dtype=np.int64))


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A time law ṡ(s) given at the grid columns, on a path.

    Attributes:
        path: The path q(s).
        s: Grid columns, shape ``(N,)``, from 0 to 1 [-].
        sd: Pseudo-velocity at each column, shape ``(N,)`` [1/s]; every interior value > 0.
            ``sd[0]`` and ``sd[-1]`` are the boundary velocities, 0 (at rest) unless the law
            starts or ends moving (``--start-velocity``, ``--end-velocity``: a move of a program
            handed over at speed).
    """

    path: Path
    s: np.ndarray
    sd: np.ndarray

    def __post_init__(self):
        s = frozen_array(self.s, "s", ndim=1)
        sd = frozen_array(self.sd, "sd", shape=s.shape)
        if s.size < 2 or s[0] != 0.0 or not np.isclose(s[-1], 1.0) or np.any(np.diff(s) <= 0):
            raise ValueError("trajectory s must increase from 0 to 1")
        if not (np.isfinite(sd[0]) and np.isfinite(sd[-1]) and sd[0] >= 0.0 and sd[-1] >= 0.0):
            raise ValueError("a trajectory's boundary velocities sd[0] and sd[-1] must be finite and >= 0")
        if np.any(sd[1:-1] <= 0):
            raise ValueError("a trajectory must move: sd > 0 between its ends")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "sd", sd)

    @property
    def moving_ends(self) -> bool:
        """The law starts or ends moving (``sd[0]`` or ``sd[-1]`` > 0): a plant must be able to
        start a run at speed and hand one over at speed (:attr:`~topto.plants.base.Plant.moving_ends`)."""
        return bool(self.sd[0] > 0.0 or self.sd[-1] > 0.0)

    @property
    def segment_sdd(self) -> np.ndarray:
        """Constant pseudo-acceleration of each segment, shape ``(N−1,)`` [1/s²]."""
        return (self.sd[1:] ** 2 - self.sd[:-1] ** 2) / (2.0 * np.diff(self.s))

    @property
    def segment_dt(self) -> np.ndarray:
        """Duration of each segment, shape ``(N−1,)`` [s]."""
        return 2.0 * np.diff(self.s) / (self.sd[1:] + self.sd[:-1])

    @property
    def knot_times(self) -> np.ndarray:
        """Time at which each column is reached, shape ``(N,)`` [s]."""
        return np.concatenate([[0.0], np.cumsum(self.segment_dt)])

    @property
    def duration(self) -> float:
        """Trajectory time T [s]."""
        return float(np.sum(self.segment_dt))

    def states_at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """``(ṡ [1/s], s̈ [1/s²])`` where the law passes the path points ``s`` (s̈ of the segment
        each point lies in)."""
        s = np.asarray(s, dtype=float)
        sd = np.sqrt(np.maximum(np.interp(s, self.s, self.sd ** 2), 0.0))
        seg = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self.s.size - 2)
        return sd, self.segment_sdd[seg]

    def sample(self, dt: float = 1e-3) -> TrajectorySample:
        """Sample at ``t = 0, dt, 2 dt, …`` up to the first sample at or after T.

        Samples after T hold the end of the path at rest. A law that ends moving goes on from its
        state at T, the state it hands over: ṡ = ``sd[-1]``, the s̈ of its last segment, and q
        moving on at that q̇ from q(1) (what the next move does; s stays 1).

        Args:
            dt: Control period [s], > 0.
        """
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"control period must be > 0, got {dt}")
        count = int(np.ceil(self.duration / dt - 1e-9)) + 1
        return self.at(np.arange(count) * dt)

    def segment_at(self, t) -> np.ndarray:
        """Grid segment in which the trajectory is at each time ``t`` [s], shape ``(K,)``.

        Times before 0 map to the first segment, times at or after T to the last.
        """
        return self._segment(np.asarray(t, dtype=float), self.knot_times)

    def _segment(self, t: np.ndarray, knots: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(knots, t, side="right") - 1, 0, self.s.size - 2)

    def at(self, t) -> TrajectorySample:
        """The trajectory at the increasing times ``t`` [s] (any spacing; after T: at the end at rest, or
        going on from its state at T, :meth:`sample`)."""
        t = np.asarray(t, dtype=float)
        knots = self.knot_times
        total = knots[-1]
        seg = self._segment(t, knots)
        tau = np.clip(t - knots[seg], 0.0, None)
        sdd_seg = self.segment_sdd[seg]
        sd0 = self.sd[seg]
        dtk = self.segment_dt[seg]
        tau = np.minimum(tau, dtk)
        sd = sd0 + sdd_seg * tau
        s = self.s[seg] + sd0 * tau + 0.5 * sdd_seg * tau ** 2
        after = t >= total
        s = np.where(after, 1.0, np.clip(s, 0.0, 1.0))
        sd = np.where(after, self.sd[-1], np.maximum(sd, 0.0))
        # At rest after a stop; after a moving end, the end's own s̈ (its q̈ is within the limits
        # there, while s̈ = 0 with ṡ > 0 is a q̈ = q″ ṡ² no row checked).
        sdd = np.where(after, self.segment_sdd[-1] if self.sd[-1] > 0.0 else 0.0, sdd_seg)
        q, dq, ddq = self.path.derivatives(s)
        qd = dq * sd[:, None]
        if self.sd[-1] > 0.0 and after.any():
            # After a moving end the arm goes on at the velocity it hands over (the next move's start):
            # a reference held at q(1) while the arm moves on is a position error a servo answers
            # with a torque spike (1.4 × joint 2's limit at the sample after the end of cosine).
            q = q + np.where(after, t - total, 0.0)[:, None] * qd
        return TrajectorySample(
            t=t, s=s, sd=sd, sdd=sdd, q=q,
            qd=qd,
            qdd=dq * sdd[:, None] + ddq * (sd ** 2)[:, None],
            segment=seg,
        )
