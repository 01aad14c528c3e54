r"""The continuous time-optimal time law on a constraint set (reachability, no grid in ṡ).

The grid learners choose ṡ among the rows of a phase grid; on 500 rows that costs about
2% of T against the continuous optimum. :func:`time_optimal` solves the same constraint
rows with ṡ² continuous, on ``points`` values of s (TOPP-RA's reachability analysis):

- each segment ``[s_k, s_{k+1}]`` has a constant ``u = s̈``, so ``x = ṡ²`` runs linearly,
  ``x_{k+1} = x_k + 2 Δs_k u``; the rows must hold at both ends of the segment with that
  ``u`` (the "interpolation" scheme), which is linear in ``u`` for a given ``x_k``;
- a backward pass finds at each s the highest ``x`` from which the end is still reachable
  (bisection in ``x``: the feasible set of a segment is a convex polygon in ``(x, u)``, so
  its ``x`` form an interval that contains 0);
- a forward pass takes the largest ``u`` that stays inside the backward pass's set.

What lies between two points is then checked at :data:`CHECK_FRACTIONS` fractions of every
segment against the rows themselves; should any row be exceeded there, the whole time law
is slowed by the factor that brings it back (every row holds at rest, so slowing helps).
"""

from __future__ import annotations

import numpy as np

from topto.core.constraints import ConstraintSet
from topto.core.errors import LearningError
from topto.core.jit import njit
from topto.core.path import Path
from topto.core.trajectory import Trajectory

__all__ = ["time_optimal", "POINTS", "CHECK_FRACTIONS", "row_excess"]

#: Points along s of the continuous solve (Δs = 5e-4, the grid checks' step).
POINTS = 2001
#: Fractions of each segment at which the solution is checked against the rows.
CHECK_FRACTIONS = 9
#: Largest ṡ² considered where no row bounds it [1/s²].
X_CAP = 1e12


@njit(cache=True)
def _u_range(a0, b0, l0, h0, a1, b1, l1, h1, x, d2, x_next_max):
    """Interval of ``u`` with rows at both ends of a segment holding from ``x`` (``d2 = 2Δs``)."""
    ulo, uhi = -np.inf, np.inf
    # x + d2 u in [0, x_next_max]
    ulo = max(ulo, -x / d2)
    uhi = min(uhi, (x_next_max - x) / d2)
    for r in range(a0.size):
        for end in range(2):
            if end == 0:
                alpha, beta, lo, hi = a0[r], b0[r] * x, l0[r], h0[r]
            else:
                alpha, beta, lo, hi = a1[r] + d2 * b1[r], b1[r] * x, l1[r], h1[r]
            if alpha > 0.0:
                ulo = max(ulo, (lo - beta) / alpha)
                uhi = min(uhi, (hi - beta) / alpha)
            elif alpha < 0.0:
                ulo = max(ulo, (hi - beta) / alpha)
                uhi = min(uhi, (lo - beta) / alpha)
            elif beta < lo or beta > hi:
                return 1.0, -1.0
    return ulo, uhi


@njit(cache=True)
def _reach(a, b, lower, upper, s, x_cap):
    """Backward reachable upper bound ``X`` and the forward greedy ``x`` (both shape ``(N,)``)."""
    n = s.size
    top = np.empty(n)
    top[n - 1] = 0.0
    for k in range(n - 2, -1, -1):
        d2 = 2.0 * (s[k + 1] - s[k])
        lo_x, hi_x = 0.0, x_cap[k]
        ul, uh = _u_range(a[k], b[k], lower[k], upper[k], a[k + 1], b[k + 1], lower[k + 1], upper[k + 1],
                          hi_x, d2, top[k + 1])
        if ul <= uh:
            top[k] = hi_x
            continue
        for _ in range(80):
            mid = 0.5 * (lo_x + hi_x)
            ul, uh = _u_range(a[k], b[k], lower[k], upper[k], a[k + 1], b[k + 1], lower[k + 1],
                              upper[k + 1], mid, d2, top[k + 1])
            if ul <= uh:
                lo_x = mid
            else:
                hi_x = mid
            if hi_x - lo_x <= 1e-13 * max(hi_x, 1.0):
                break
        top[k] = lo_x
    x = np.empty(n)
    x[0] = 0.0
    for k in range(n - 1):
        d2 = 2.0 * (s[k + 1] - s[k])
        ul, uh = _u_range(a[k], b[k], lower[k], upper[k], a[k + 1], b[k + 1], lower[k + 1], upper[k + 1],
                          x[k], d2, top[k + 1])
        u = uh if ul <= uh else max(ul, -x[k] / d2)
        x[k + 1] = min(max(x[k] + d2 * u, 0.0), top[k + 1])
    x[n - 1] = 0.0
    return top, x


def row_excess(constraints: ConstraintSet, trajectory: Trajectory, fractions: int = CHECK_FRACTIONS) -> float:
    """Largest ``value / bound`` of any row on the far side of 0 (≤ 1: every row holds), checked at
    ``fractions`` points of every segment of ``trajectory``'s constant-s̈ time law."""
    s0, s1 = trajectory.s[:-1], trajectory.s[1:]
    x0, x1 = trajectory.sd[:-1] ** 2, trajectory.sd[1:] ** 2
    sdd = trajectory.segment_sdd
    lam = np.linspace(0.0, 1.0, fractions)
    s = (s0[:, None] + lam[None, :] * (s1 - s0)[:, None]).ravel()
    x = (x0[:, None] + lam[None, :] * (x1 - x0)[:, None]).ravel()
    u = np.repeat(sdd, fractions)
    worst = 0.0
    step = 1 << 15
    for k in range(0, s.size, step):
        rows = constraints.rows(np.clip(s[k:k + step], 0.0, 1.0))
        value = rows.a * u[k:k + step, None] + rows.b * x[k:k + step, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            up = np.where(value > 0, value / rows.upper, 0.0)
            lo = np.where(value < 0, value / rows.lower, 0.0)
        ratio = np.nan_to_num(np.maximum(up, lo), nan=np.inf, posinf=np.inf)
        worst = max(worst, float(ratio.max()) if ratio.size else 0.0)
    return worst


def time_optimal(constraints: ConstraintSet, path: Path, points: int = POINTS) -> Trajectory:
    """The time-optimal time law of ``path`` under ``constraints``, from rest to rest.

    Args:
        constraints: Rows linear in (s̈, ṡ²) at any s.
        path: The path the rows are about (the trajectory's geometry).
        points: Values of s, uniform on [0, 1].

    Raises:
        LearningError: the rows leave no motion somewhere on the path.
    """
    s = np.linspace(0.0, 1.0, int(points))
    rows = constraints.rows(s)
    x_cap = np.minimum(constraints.mvc(s) ** 2, X_CAP)
    _, x = _reach(rows.a, rows.b, rows.lower, rows.upper, s, x_cap)
    if np.any(x[1:-1] <= 0.0):
        k = int(np.argmax(x[1:-1] <= 0.0)) + 1
        raise LearningError(f"the constraints leave no motion at s = {s[k]:.4g}")
    trajectory = Trajectory(path, s, np.sqrt(x))
    excess = row_excess(constraints, trajectory)
    if not np.isfinite(excess):
        raise LearningError("the constraints leave no motion somewhere on the path (a row allows rest only)")
    if excess > 1.0:
        # Slowing by k scales s̈ and ṡ² by k²: every row value moves towards 0, which each row allows.
        scale = (1.0 - 1e-9) / excess
        trajectory = Trajectory(path, s, np.sqrt(x * scale))
    return trajectory
