r"""Constraint sets in the phase plane.

Every constraint topto handles is *linear in (s̈, ṡ²)* at a fixed s:

.. math::  \text{lower}(s) \le a(s)\,\ddot s + b(s)\,\dot s^2 \le \text{upper}(s)

- joint acceleration (paper eqs. 9–11): ``a = q'_i``, ``b = q''_i``, bounds ``±amax_i``;
- joint velocity (eq. 8): ``a = 0``, ``b = q'_i²``, upper ``vmax_i²`` — a pure state
  constraint, which is also what an acceleration row becomes where ``q'_i ≈ 0``;
- (later) torques from a model, ``τ = M q' s̈ + (M q'' + C q'²) ṡ² + g``.

Writing the rows this way removes the paper's division by ``q'_i`` (eqs. 10–13): the
sign of ``q'_i`` and the case ``q'_i ≈ 0`` need no special branches.

A grid action (i, j) → (i+1, j') is a segment of constant pseudo-acceleration
``s̈ = (x1 − x0) / (2Δs)`` with ``x = ṡ²`` varying linearly in s. The constraints are
checked at several fractions λ of every segment (both ends included, DESIGN.md §1):
at λ each row is linear in ``x1`` for a given ``x0``, so the feasible next
velocities form an interval, rounded inwards to grid indices. The number of
fractions adapts: a segment is checked ever more densely while that still
changes its ranges, so that coarse grids on wiggly paths are safe too.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from topto.core.arrays import frozen_array
from topto.core.errors import ConfigError
from topto.core.grid import PhaseGrid
from topto.core.path import Path
from topto.core.ranges import action_ranges

__all__ = ["LinearRows", "ConstraintSet", "KinematicConstraints", "ActionTable",
           "SEGMENT_FRACTIONS", "validate_limits"]

#: Fractions λ of each grid segment at which the constraints are checked first.
#: 0 and 1 are the segment's two states; the interior points keep the executed
#: trajectory within the limits between grid points, where q'(s) and q''(s) change.
SEGMENT_FRACTIONS = np.linspace(0.0, 1.0, 5)
#: Largest step in s between two checked points of a segment before refinement [-]: a
#: coarse grid is checked as finely along the path as a fine one. (On a 48-column grid the
#: first 5 points missed a velocity excess of 2e-6 at 1.4 % of a segment, where q'(s)
#: turns; the paper's 350- and 550-column grids already meet it.)
MAX_CHECK_STEP = 5e-4
#: Most check points per segment of the adaptive refinement (see ``action_table``).
MAX_FRACTIONS = 4097
#: A segment's checks stop once this many doublings in a row changed none of its ranges.
STABLE_DOUBLINGS = 3
#: Relative margin by which kinematic limits are tightened in the grid's action
#: ranges, so that what lies between two checked points stays inside the limits.
LIMIT_MARGIN = 1e-6
#: Rows evaluated at once (bounds the memory of tall grids).
CHUNK_POINTS = 1 << 17


@dataclass(frozen=True, eq=False)
class LinearRows:
    """Rows ``lower ≤ a s̈ + b ṡ² ≤ upper`` at ``K`` values of s, ``R`` rows each.

    All four arrays have shape ``(K, R)``. Bounds may be ±inf.
    """

    a: np.ndarray
    b: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        a = frozen_array(self.a, "a", ndim=2)
        for name in ("b", "lower", "upper"):
            arr = frozen_array(getattr(self, name), name, shape=a.shape,
                               finite=name == "b")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "a", a)
        if np.any(np.isnan(self.lower)) or np.any(np.isnan(self.upper)):
            raise ValueError("row bounds contain NaN")
        if np.any(self.lower > 0) or np.any(self.upper < 0):
            # (s̈, ṡ) = (0, 0) must be feasible: a robot at rest obeys its limits.
            raise ValueError("row bounds must contain 0 (lower ≤ 0 ≤ upper)")


def sdd_bounds(a, b, lower, upper, x):
    """``(s̈_min, s̈_max)`` allowed by rows ``lower ≤ a s̈ + b x ≤ upper`` at ṡ² = ``x``.

    The rows lie along the last axis (``x`` broadcasts against them). A state that
    violates a pure state row (``a = 0``) gets ``s̈_min = +inf, s̈_max = −inf``.
    """
    moving = a != 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(moving, (lower - b * x) / a, -np.inf)
        r2 = np.where(moving, (upper - b * x) / a, np.inf)
    lo = np.max(np.minimum(r1, r2), axis=-1)
    hi = np.min(np.maximum(r1, r2), axis=-1)
    bx = b * x
    state_ok = np.all(moving | ((lower <= bx) & (bx <= upper)), axis=-1)
    return np.where(state_ok, lo, np.inf), np.where(state_ok, hi, -np.inf)


class ConstraintSet(abc.ABC):
    """Constraints of a path in the phase plane.

    Subclasses implement :meth:`rows`; the maximum-velocity curve, the per-state
    pseudo-acceleration bounds and the grid's action table follow from them.
    """

    #: Registry name, for reports.
    name: str = "constraints"

    @abc.abstractmethod
    def rows(self, s: np.ndarray) -> LinearRows:
        """The constraint rows at the path parameters ``s`` (1-D) [-]."""

    # Derived quantities ------------------------------------------------------
    def mvc(self, s) -> np.ndarray:
        """Maximum-velocity curve: the largest ṡ [1/s] with a feasible s̈ at each s.

        ``inf`` where nothing bounds ṡ.
        """
        s = np.atleast_1d(np.asarray(s, dtype=float))
        step = 4096                      # the pairwise test needs (K, R, R) arrays
        return np.sqrt(np.concatenate([_max_sd2(self.rows(s[k:k + step]))
                                       for k in range(0, s.size, step)] or [np.zeros(0)]))

    def accel_bounds(self, s, sd) -> tuple[np.ndarray, np.ndarray]:
        """Per-state bounds ``(s̈_min, s̈_max)`` [1/s²] (paper eqs. 12–13).

        ``s`` and ``sd`` broadcast together (1-D). A state that violates a pure
        state constraint gets ``s̈_min = +inf, s̈_max = −inf``; a state is infeasible
        when ``s̈_min > s̈_max``.
        """
        s, sd = np.broadcast_arrays(np.atleast_1d(np.asarray(s, float)),
                                    np.atleast_1d(np.asarray(sd, float)))
        rows = self.rows(s)
        return sdd_bounds(rows.a, rows.b, rows.lower, rows.upper, (sd ** 2)[:, None])

    def action_table(self, grid: PhaseGrid) -> "ActionTable":
        """The feasible next-velocity index range of every grid state.

        The range of state (i, j) is ``[lo[i, j], hi[i, j]]`` (empty when
        ``lo > hi``): every j' in it keeps all rows satisfied at every checked
        fraction of the segment from s_i to s_{i+1}.

        The fractions adapt to the path: each segment is checked at
        :data:`SEGMENT_FRACTIONS` (more where a segment is longer than
        :data:`MAX_CHECK_STEP` allows), then at twice as many points, and so on until
        :data:`STABLE_DOUBLINGS` doublings in a row change none of its ranges (up
        to :data:`MAX_FRACTIONS`). A coarse grid on a wiggly path is thus checked
        densely, and a fine grid on a smooth path cheaply.
        """
        count = max(SEGMENT_FRACTIONS.size, int(np.ceil(grid.ds / MAX_CHECK_STEP)) + 1)
        lo, hi = self._ranges(grid, np.arange(grid.n - 1), count)
        todo = np.arange(grid.n - 1)
        calm = np.zeros(grid.n - 1, np.int64)          # doublings in a row without change
        while todo.size and count < MAX_FRACTIONS:
            count = 2 * count - 1                      # keeps the previous points
            lo2, hi2 = self._ranges(grid, todo, count)
            changed = np.any((lo2 != lo[todo]) | (hi2 != hi[todo]), axis=1)
            lo[todo], hi[todo] = lo2, hi2
            calm[todo] = np.where(changed, 0, calm[todo] + 1)
            todo = todo[calm[todo] < STABLE_DOUBLINGS]
        return ActionTable(lo=lo, hi=hi)

    def _ranges(self, grid: PhaseGrid, segments: np.ndarray, count: int):
        """Ranges of the states of ``segments``, checked at ``count`` fractions each."""
        lam = np.linspace(0.0, 1.0, count)
        lo = np.empty((segments.size, grid.m), np.int32)
        hi = np.empty((segments.size, grid.m), np.int32)
        step = max(1, CHUNK_POINTS // count)
        for k0 in range(0, segments.size, step):
            seg = segments[k0:k0 + step]
            s_pts = (grid.s[seg, None] + lam[None, :] * grid.ds).ravel()
            rows = self.rows(np.clip(s_pts, 0.0, 1.0))
            shape = (seg.size, count, rows.a.shape[1])
            a, b, lower, upper = (_kernel_input(x.reshape(shape)) for x in (rows.a, rows.b, rows.lower, rows.upper))
            lo[k0:k0 + seg.size], hi[k0:k0 + seg.size] = action_ranges(a, b, lower, upper, lam, grid.sd, grid.ds)
        return lo, hi


@dataclass(frozen=True, eq=False)
class ActionTable:
    """Next-velocity index ranges ``lo[i, j] … hi[i, j]`` for ``i < N − 1`` (int32)."""

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self):
        lo = frozen_array(self.lo, "lo", ndim=2, dtype=np.int32)
        hi = frozen_array(self.hi, "hi", shape=lo.shape, dtype=np.int32)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)


def _max_sd2(rows: LinearRows) -> np.ndarray:
    """Largest ṡ² with a non-empty s̈ interval at each row set (``inf`` if unbounded)."""
    a, b, lower, upper = rows.a, rows.b, rows.lower, rows.upper
    moving = a != 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        # Pure state rows: lower ≤ b x ≤ upper with x ≥ 0.
        state = np.where(b > 0, upper / b, np.where(b < 0, lower / b, np.inf))
        xmax = np.min(np.where(moving, np.inf, state), axis=1)
        # Rows with a ≠ 0 give s̈ ∈ [α + β x, γ + β x]; every pair (r, p) needs
        # α_r + β_r x ≤ γ_p + β_p x, which bounds x where β_r > β_p.
        safe_a = np.where(moving, a, 1.0)
        beta = np.where(moving, -b / safe_a, 0.0)
        alpha = np.where(moving, np.where(a > 0, lower, upper) / safe_a, -np.inf)
        gamma = np.where(moving, np.where(a > 0, upper, lower) / safe_a, np.inf)
        dbeta = beta[:, :, None] - beta[:, None, :]
        gap = gamma[:, None, :] - alpha[:, :, None]
        pair = np.where(dbeta > 0, gap / np.where(dbeta > 0, dbeta, 1.0), np.inf)
        pair = np.where(np.isnan(pair), np.inf, pair)
    return np.minimum(xmax, pair.min(axis=(1, 2)))


def validate_limits(values, dof: int, what: str, unit: str) -> np.ndarray:
    """Check a per-joint limit vector: length ``dof``, finite and > 0."""
    arr = np.asarray(values, dtype=float).ravel()
    if arr.size != dof:
        raise ConfigError(f"{what} limits have {arr.size} values, the robot has {dof} joints")
    bad = ~np.isfinite(arr) | (arr <= 0)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ConfigError(f"{what} limit of joint {k + 1} is {arr[k]:g} {unit}; limits must be finite and > 0")
    return arr


class KinematicConstraints(ConstraintSet):
    """Joint velocity and acceleration limits along a path (paper eqs. 8–13).

    Args:
        path: The path q(s).
        velocity: Joint velocity limits ``|q̇_i| ≤ v_i`` [rad/s], shape ``(dof,)``.
        acceleration: Joint acceleration limits ``|q̈_i| ≤ a_i`` [rad/s²], shape ``(dof,)``.
    """

    name = "kinematic"

    def __init__(self, path: Path, velocity, acceleration):
        self.path = path
        self.velocity = validate_limits(velocity, path.dof, "velocity", "rad/s")
        self.acceleration = validate_limits(acceleration, path.dof, "acceleration", "rad/s²")

    def rows(self, s: np.ndarray) -> LinearRows:
        """Acceleration and velocity rows, the limits tightened by :data:`LIMIT_MARGIN`."""
        _, dq, ddq = self.path.derivatives(np.asarray(s, dtype=float))
        k, n = dq.shape
        shrink = 1.0 - LIMIT_MARGIN
        acc = np.broadcast_to(self.acceleration * shrink, (k, n))
        vel2 = np.broadcast_to((self.velocity * shrink) ** 2, (k, n))
        return LinearRows(
            a=np.hstack([dq, np.zeros((k, n))]),
            b=np.hstack([ddq, dq ** 2]),
            lower=np.hstack([-acc, np.full((k, n), -np.inf)]),
            upper=np.hstack([acc, vel2]),
        )


def _kernel_input(x: np.ndarray) -> np.ndarray:
    """``x`` C-contiguous and read-only, the one array type the kernel is compiled for in advance
    (numba compiles again for each layout and write flag; a set's rows may come as views)."""
    x = np.ascontiguousarray(x)
    if x.flags.writeable:
        x = x.view()            # read-only without a copy; the caller's array stays writable
        x.setflags(write=False)
    return x
