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

The kinematic rows, which the safety gate holds at every instant the plant reads, are checked
more densely where that still finds more (:func:`kinematic_excess`): a dense waypoint
spline's curvature turns between 9 points (a CAM export's plan was 7% over its acceleration
limit between them). A segment over them there has the bounds at its two points drawn in by
its excess and the law is solved again (:data:`TIGHTENINGS` times at most), so the slowing
stays where the path needs it.

With ``smooth``, the law is averaged over a time window (:func:`smoothed`: s̈ ramps instead of
stepping, which a servo follows with far smaller transients) and the same drawing in happens
where the average goes over a row.
"""

from __future__ import annotations

import weakref

import numpy as np

from topto.core.constraints import MAX_FRACTIONS, ConstraintSet, KinematicConstraints
from topto.core.errors import InfeasiblePath, LearningError
from topto.core.jerk import (
    JERK_MARGIN,
    ROW_PERIOD,
    AveragedLaw,
    by_point,
    clip_peaks,
    clipped,
    end_window,
    jerk_excess,
    jerk_limited,
    row_ratios,
    shortest_window,
    verified,
)
from topto.core.jit import njit
from topto.core.path import Path
from topto.core.problem import boundary_velocities
from topto.core.trajectory import Trajectory

__all__ = ["time_optimal", "smoothed", "POINTS", "CHECK_FRACTIONS", "TIGHTENINGS", "row_excess", "kinematic_excess",
           "path_fractions"]

#: Points along s of the continuous solve (Δs = 5e-4, the grid checks' step).
POINTS = 2001
#: Fractions of each segment at which the solution is checked against the rows.
CHECK_FRACTIONS = 9
#: Largest ṡ² considered where no row bounds it [1/s²].
X_CAP = 1e12
#: Solves that draw in the bounds of segments found over a kinematic row between their points.
TIGHTENINGS = 6
#: Relative rise of a segment's largest |q′| or |q″| under a doubling of its check points below
#: which the doubling counts as calm [-]; CALM_DOUBLINGS calm ones in a row stop them.
RAISED = 1e-5
CALM_DOUBLINGS = 2
#: Time between the columns a smoothed law adds where it is slow [s].
COLUMN_PERIOD = 2.5e-4
#: Segments each side of one a smoothed law goes over whose bounds are drawn in with it.
SMOOTH_REACH = 10
#: Solves with every bound drawn in that replace the final slowing of a law with moving ends.
EXTRA_SOLVES = 4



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
def _reach(a, b, lower, upper, s, x_cap, x_start, x_end):
    """Backward reachable upper bound ``X`` towards ``ṡ² ≤ x_end`` at the end, and the forward greedy
    ``x`` from ``x_start`` (both shape ``(N,)``; ``x[-1]`` may fall short of ``x_end``)."""
    n = s.size
    top = np.empty(n)
    top[n - 1] = x_end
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
    x[0] = x_start
    for k in range(n - 1):
        d2 = 2.0 * (s[k + 1] - s[k])
        ul, uh = _u_range(a[k], b[k], lower[k], upper[k], a[k + 1], b[k + 1], lower[k + 1], upper[k + 1],
                          x[k], d2, top[k + 1])
        u = uh if ul <= uh else max(ul, -x[k] / d2)
        x[k + 1] = min(max(x[k] + d2 * u, 0.0), top[k + 1])
    if x_end == 0.0:
        x[n - 1] = 0.0
    return top, x


def row_excess(constraints: ConstraintSet, trajectory: Trajectory, fractions: int = CHECK_FRACTIONS) -> float:
    """Largest ``value / bound`` of any row on the far side of 0 (≤ 1: every row holds), checked at
    ``fractions`` points of every segment of ``trajectory``'s constant-s̈ time law."""
    worst = _segment_excess(constraints, trajectory, np.arange(trajectory.s.size - 1), fractions)
    return float(worst.max()) if worst.size else 0.0


class _KinematicRows:
    """The kinematic rows alone of a constraint set built on :class:`KinematicConstraints`."""

    def __init__(self, constraints: KinematicConstraints):
        self.constraints = constraints

    def rows(self, s):
        return KinematicConstraints.rows(self.constraints, s)


#: Check points per segment each path needs, by path and number of points (computed once).
_FRACTIONS: "weakref.WeakKeyDictionary[Path, dict[int, np.ndarray]]" = weakref.WeakKeyDictionary()


def path_fractions(path: Path, points: int) -> np.ndarray:
    """Check points each of the ``points − 1`` segments of a uniform split of ``path`` needs so
    that q′ and q″ do not turn unseen between them: from :data:`CHECK_FRACTIONS`, doubled on each
    segment while that still raises any joint's largest |q′| or |q″| on it by more than RAISED
    of that joint's largest on the path, :data:`CALM_DOUBLINGS` times in a row (a property of
    the path alone, kept for the next solve when the path can be a weak dictionary key)."""
    try:
        known = _FRACTIONS.setdefault(path, {})
    except TypeError:                   # a plugin's path that cannot be weakly referenced or hashed
        known = {}
    if points in known:
        return known[points]
    edges = np.linspace(0.0, 1.0, points)

    def peaks(segments, count):
        lam = np.linspace(0.0, 1.0, count)
        at = (edges[segments, None] + lam[None, :] * (edges[segments + 1] - edges[segments])[:, None]).ravel()
        d = path.derivatives(at)
        both = np.hstack([np.abs(d.dq), np.abs(d.ddq)])
        return both.reshape(segments.size, count, -1).max(axis=1)

    segments = np.arange(points - 1)
    need = np.full(segments.size, CHECK_FRACTIONS, np.int64)
    worst = peaks(segments, CHECK_FRACTIONS)
    # A rise counts against the largest |q′| (|q″|) of that joint anywhere on the path: near
    # a zero of q″ any change is large relative to the value, and harmless to the limits.
    scale = RAISED * np.maximum(worst.max(axis=0), 1e-12)
    todo, calm, count = segments, np.zeros(segments.size, np.int64), CHECK_FRACTIONS
    while todo.size and count < MAX_FRACTIONS:
        count = 2 * count - 1                          # keeps the previous points
        now = peaks(todo, count)
        raised = np.any(now > worst[todo] + scale, axis=1)
        worst[todo] = np.maximum(worst[todo], now)
        need[todo[raised]] = count
        calm[todo] = np.where(raised, 0, calm[todo] + 1)
        todo = todo[calm[todo] < CALM_DOUBLINGS]
    known[points] = need
    return need


def kinematic_excess(constraints: ConstraintSet, trajectory: Trajectory, points: int = POINTS) -> np.ndarray:
    """Largest kinematic row ratio of each segment of ``trajectory`` where its path needs more
    check points than :data:`CHECK_FRACTIONS` (:func:`path_fractions`); zeros elsewhere, which
    :func:`row_excess` checks, and for a set without kinematic rows. A trajectory on columns that
    are not uniform in s (a smoothed law) has each segment checked with the points of the
    segment of the uniform split into ``points`` its middle lies in (the columns of a smoothed
    law hold those of the uniform law it came from, so its segments are no longer)."""
    segments = np.arange(trajectory.s.size - 1)
    worst = np.zeros(segments.size)
    if not isinstance(constraints, KinematicConstraints):
        return worst
    if np.allclose(np.diff(trajectory.s), 1.0 / segments.size, rtol=1e-9, atol=0.0):
        need = path_fractions(trajectory.path, trajectory.s.size)
    else:
        middle = 0.5 * (trajectory.s[1:] + trajectory.s[:-1])
        need = path_fractions(trajectory.path, points)[np.clip((middle * (points - 1)).astype(np.int64), 0,
                                                               points - 2)]
    kinematic = _KinematicRows(constraints)
    for count in np.unique(need[need > CHECK_FRACTIONS]):
        group = segments[need == count]
        worst[group] = _segment_excess(kinematic, trajectory, group, int(count))
    return worst


def _segment_excess(constraints, trajectory: Trajectory, segments: np.ndarray, fractions: int) -> np.ndarray:
    """The largest row ratio of each of ``segments`` at ``fractions`` points of it."""
    s0, s1 = trajectory.s[segments], trajectory.s[segments + 1]
    x0, x1 = trajectory.sd[segments] ** 2, trajectory.sd[segments + 1] ** 2
    sdd = trajectory.segment_sdd[segments]
    lam = np.linspace(0.0, 1.0, fractions)
    out = np.zeros(segments.size)
    step = max(1, (1 << 15) // fractions)
    for k in range(0, segments.size, step):
        part = slice(k, k + step)
        s = (s0[part, None] + lam[None, :] * (s1 - s0)[part, None]).ravel()
        x = (x0[part, None] + lam[None, :] * (x1 - x0)[part, None]).ravel()
        u = np.repeat(sdd[part], fractions)
        rows = constraints.rows(np.clip(s, 0.0, 1.0))
        value = rows.a * u[:, None] + rows.b * x[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            up = np.where(value > 0, value / rows.upper, 0.0)
            lo = np.where(value < 0, value / rows.lower, 0.0)
        ratio = np.nan_to_num(np.maximum(up, lo), nan=np.inf, posinf=np.inf)
        out[part] = ratio.max(axis=1).reshape(-1, fractions).max(axis=1) if ratio.shape[1] else 0.0
    return out


def time_optimal(constraints: ConstraintSet, path: Path, points: int = POINTS, smooth: float = 0.0,
                 tightenings: int = TIGHTENINGS, jerk=None, boundary=(0.0, 0.0)) -> Trajectory:
    """The time-optimal time law of ``path`` under ``constraints``, from rest to rest or between
    the ``boundary`` velocities.

    Args:
        constraints: Rows linear in (s̈, ṡ²) at any s.
        path: The path the rows are about (the trajectory's geometry).
        points: Values of s, uniform on [0, 1].
        smooth: Average the law's path position over this window in time [s] (:func:`smoothed`),
            the bounds drawn in where the average goes over a row and the law solved again.
        tightenings: Most solves (what a row still exceeds after them slows the whole law).
        jerk: Per-joint jerk limits [rad/s³] (None: none): the law is averaged over the shortest
            window that keeps them (:class:`~topto.core.jerk.AveragedLaw`, replacing ``smooth``),
            the bounds drawn in where the average goes over a row, as with ``smooth``.
        boundary: ``(ṡ at s = 0, ṡ at s = 1)`` [1/s], ≥ 0: a law that starts or ends moving (a move
            handed over at speed). An average over a window (``smooth``, ``jerk``) starts and ends
            at rest, so neither is taken with a moving boundary.

    Raises:
        LearningError: the rows leave no motion somewhere on the path.
        InfeasiblePath: the rows cannot keep the start velocity or reach the end one.
        ValueError: a moving boundary with ``smooth`` or ``jerk``, or a boundary velocity < 0.
    """
    start, end = boundary_velocities(boundary)
    moving = start > 0.0 or end > 0.0
    if moving and (smooth > 0.0 or jerk is not None):
        raise ValueError("a law averaged in time (smoothing, jerk limits) starts and ends at rest: it takes no "
                         "start or end velocity")
    s = np.linspace(0.0, 1.0, int(points))
    rows = constraints.rows(s)
    x_cap = np.minimum(constraints.mvc(s) ** 2, X_CAP)
    if jerk is not None:
        return _averaged_optimal(constraints, path, s, rows, x_cap, np.asarray(jerk, dtype=float), tightenings)
    shrink = np.ones(s.size)
    for _ in range(max(int(tightenings), 1)):
        trajectory = _solve_shrunk(rows, s, x_cap, path, shrink, boundary=(start, end))
        if smooth > 0.0:
            trajectory = smoothed(trajectory, smooth)
            between = _excess_by_point(constraints, trajectory, s)
        else:
            between = kinematic_excess(constraints, trajectory)
        if between.max(initial=0.0) <= 1.0:
            break
        over = np.where(between > 1.0, between * (1.0 + 1e-6), 1.0)
        shrink *= np.maximum(np.r_[over, 1.0], np.r_[1.0, over])
    dense = between if smooth <= 0.0 else kinematic_excess(constraints, trajectory, s.size)
    excess = max(row_excess(constraints, trajectory), dense.max(initial=0.0))
    if not np.isfinite(excess):
        raise LearningError("the constraints leave no motion somewhere on the path (a row allows rest only)")
    if excess > 1.0 and moving:
        # Slowing the law as a whole would change its boundary velocities: its bounds are drawn
        # in everywhere by what is left over and it is solved again, which keeps them.
        for _ in range(EXTRA_SOLVES):
            shrink *= excess * (1.0 + 1e-6)
            trajectory = _solve_shrunk(rows, s, x_cap, path, shrink, boundary=(start, end))
            excess = max(row_excess(constraints, trajectory),
                         kinematic_excess(constraints, trajectory).max(initial=0.0))
            if excess <= 1.0:
                return trajectory
        raise LearningError(f"the law between the boundary velocities {start:g} and {end:g} /s is still "
                            f"{excess:.6g} × a row after {EXTRA_SOLVES} more solves")
    if excess > 1.0:
        # Slowing by k scales s̈ and ṡ² by k²: every row value moves towards 0, which each row allows.
        scale = (1.0 - 1e-9) / excess
        trajectory = Trajectory(path, trajectory.s, trajectory.sd * np.sqrt(scale))
    return trajectory


def _solve_shrunk(rows, s, x_cap, path, shrink, moving_shrink=None, boundary=(0.0, 0.0)) -> Trajectory:
    """The reachability law on ``rows`` with every row's bounds divided by ``shrink`` and, further,
    those of the rows that bound s̈ (``a ≠ 0``) by ``moving_shrink`` (both ``(N,)``; None: no further),
    from ṡ = ``boundary[0]`` at s = 0 to ``boundary[1]`` at s = 1 [1/s].

    Raises:
        InfeasiblePath: the rows cannot keep the start velocity or cannot reach the end one.
    """
    factor = shrink[:, None] if moving_shrink is None else \
        shrink[:, None] * np.where(rows.a != 0.0, moving_shrink[:, None], 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        lower, upper = rows.lower / factor, rows.upper / factor
    start, end = (float(v) for v in boundary)
    if end ** 2 > x_cap[-1]:
        raise InfeasiblePath(f"the end velocity {end:g} /s is more than the constraints allow at s = 1 on this path "
                             f"(at most {np.sqrt(x_cap[-1]):.4g} /s)")
    top, x = _reach(rows.a, rows.b, lower, upper, s, x_cap, start ** 2, end ** 2)
    if start ** 2 > top[0]:
        # From a speed above the backward pass's bound no admissible s̈ keeps the path within the rows.
        raise InfeasiblePath(f"the start velocity {start:g} /s is more than the constraints allow at s = 0 on this "
                             f"path (at most {np.sqrt(max(top[0], 0.0)):.4g} /s, reaching the end velocity {end:g} /s)")
    if end > 0.0 and x[-1] < end ** 2 * (1.0 - 1e-9):
        raise InfeasiblePath(f"the end velocity {end:g} /s cannot be reached within the constraints (at most "
                             f"{np.sqrt(max(x[-1], 0.0)):.4g} /s at s = 1 from the start velocity {start:g} /s)")
    if np.any(x[1:-1] <= 0.0):
        k = int(np.argmax(x[1:-1] <= 0.0)) + 1
        raise LearningError(f"the constraints leave no motion at s = {s[k]:.4g}")
    x[-1] = end ** 2
    return Trajectory(path, s, np.sqrt(x))


def _averaged_optimal(constraints: ConstraintSet, path: Path, s: np.ndarray, rows, x_cap, jerk: np.ndarray,
                      tightenings: int) -> AveragedLaw:
    """:func:`time_optimal` within ``jerk`` limits: the fastest of the solve averaged over the
    window it needs as it is; over the window its start and end need (the least an average from
    rest can have), its s̈ bounds drawn in where its jumps are then too large for it; and with its
    peaks held (:func:`~topto.core.jerk.clipped`) over the window that needs. In each, the bounds
    are drawn in where the average goes over a row (:func:`_drawn_in`)."""
    plan = _solve_shrunk(rows, s, x_cap, path, np.ones(s.size))
    full = shortest_window(plan, jerk)
    held = clipped(plan, jerk)
    best, failure = None, None
    tries = [(full, False), (end_window(plan, jerk), False)] + ([] if held is None else [(held[1], True)])
    for window, clip in tries:
        try:
            law = _drawn_in(constraints, rows, s, x_cap, path, jerk, window, tightenings, clip)
        except LearningError as exc:
            failure = exc
            continue
        if best is None or law.duration < best.duration:
            best = law
    if best is None:
        assert failure is not None
        raise failure
    return verified(best, jerk * (1.0 - JERK_MARGIN / 2), constraints)


def _drawn_in(constraints, rows, s, x_cap, path, jerk, window: float, tightenings: int,
              clip: bool = False) -> AveragedLaw:
    """The solve (its peaks held, :func:`~topto.core.jerk.clip_peaks`, with ``clip``) averaged over
    ``window``, its bounds drawn in where the average goes over a row and its s̈ bounds where it
    goes over a jerk limit, :data:`TIGHTENINGS` solves at most; what is left over after them takes
    the window that plan needs, then slows the law as a whole."""
    shrink, moving = np.ones(s.size), np.ones(s.size)
    plan = law = None
    rows_over = jerk_over = np.zeros(s.size - 1)
    for _ in range(max(int(tightenings), 1)):
        plan = _solve_shrunk(rows, s, x_cap, path, shrink, moving)
        if clip:
            plan = clip_peaks(plan, window, jerk)
        law = AveragedLaw.of(plan, window)
        rows_over, jerk_over = averaged_excess(constraints, law, s), jerk_excess(law, jerk, s)
        if max(rows_over.max(initial=0.0), jerk_over.max(initial=0.0)) <= 1.0:
            return law
        for over, factor in ((rows_over, shrink), (jerk_over, moving)):
            over = np.where(over > 1.0, over * (1.0 + 1e-6), 1.0)
            factor *= np.maximum(np.r_[over, 1.0], np.r_[1.0, over])
    assert plan is not None and law is not None
    if jerk_over.max(initial=0.0) > 1.0:
        law = jerk_limited(plan, jerk)
        rows_over = averaged_excess(constraints, law, s)
    # Slowed as a whole by what its rows still exceed (:meth:`~topto.core.jerk.AveragedLaw.slowed`).
    excess = rows_over.max(initial=0.0)
    if not np.isfinite(excess):
        raise LearningError("the constraints leave no motion somewhere on the path (a row allows rest only)")
    return law if excess <= 1.0 else law.slowed(np.sqrt(excess / (1.0 - 1e-9)))


def averaged_excess(constraints: ConstraintSet, law: AveragedLaw, s: np.ndarray) -> np.ndarray:
    """Largest row ratio of the averaged ``law``, sampled at :data:`~topto.core.jerk.ROW_PERIOD`,
    over each segment of the uniform points ``s``, widened by the window's span (:func:`~topto.core.jerk.by_point`)."""
    sample = law.sample(ROW_PERIOD)
    return by_point(law, sample.s, row_ratios(constraints, sample), s)


def _excess_by_point(constraints: ConstraintSet, trajectory: Trajectory, s: np.ndarray) -> np.ndarray:
    """Largest row ratio of a smoothed ``trajectory`` over each segment of the uniform points ``s``,
    widened by :data:`SMOOTH_REACH` segments each side (the average mixes the law's neighbours)."""
    # Both ends and the middle of each segment: where to draw in, not the final check (which
    # time_optimal makes at CHECK_FRACTIONS).
    own = np.maximum(_segment_excess(constraints, trajectory, np.arange(trajectory.s.size - 1), 3),
                     kinematic_excess(constraints, trajectory, s.size))
    middle = 0.5 * (trajectory.s[1:] + trajectory.s[:-1])
    index = np.clip((middle * (s.size - 1)).astype(np.int64), 0, s.size - 2)
    worst = np.zeros(s.size - 1)
    np.maximum.at(worst, index, own)
    widened = worst.copy()
    for k in range(1, SMOOTH_REACH + 1):
        widened[k:] = np.maximum(widened[k:], worst[:-k])
        widened[:-k] = np.maximum(widened[:-k], worst[k:])
    return widened


def smoothed(trajectory: Trajectory, window: float) -> Trajectory:
    """``trajectory`` with its path position averaged over ``window`` seconds in time.

    A time-optimal law switches s̈ between its bounds at once; each switch is a step in the torque
    the servo must follow, and the servo answers with a transient that no torque limit on the
    reference holds (measured on a 3 kg payload: up to 1.3 × a wrist's limit). The moving
    average turns each step of s̈ into a ramp of ``window`` seconds (|s⃛| ≤ Δs̈ / window) and
    costs about ``window`` in T. The average of states within the rows need not be within them:
    :func:`time_optimal` with ``smooth`` checks it and solves again where it is not. The result
    has the columns of ``trajectory`` and one every :data:`COLUMN_PERIOD` of its own time.

    Args:
        trajectory: A time law from rest to rest.
        window: Averaging window [s]; 0 returns ``trajectory``.
    """
    if window <= 0.0:
        return trajectory
    if trajectory.moving_ends:
        raise ValueError("an average in time starts and ends at rest: it takes no law that starts or ends moving")
    dt = min(window / 20.0, trajectory.duration / 2000.0, COLUMN_PERIOD)
    n = max(int(round(window / dt)), 2)
    t = np.arange(int(np.ceil(trajectory.duration / dt)) + n + 2) * dt
    s = trajectory.at(t).s
    # s(t) is 0 before the start: the mean over [t − window, t] of s, and its derivative.
    total = np.concatenate([[0.0], np.cumsum(s)])
    index = np.arange(t.size)
    first = np.maximum(index - n + 1, 0)
    mean = (total[index + 1] - total[first]) / n
    before = np.where(index - n >= 0, s[np.maximum(index - n, 0)], 0.0)
    rate = (s - before) / (n * dt)
    end = int(np.argmax(mean >= 1.0 - 1e-12)) if np.any(mean >= 1.0 - 1e-12) else mean.size - 1
    mean, rate = np.maximum.accumulate(mean[:end + 1]), rate[:end + 1]
    # rate[i] is the difference mean[i] − mean[i − 1] over dt: the velocity half a step back.
    mean = np.r_[0.0, 0.5 * (mean[1:] + mean[:-1])]
    # Columns where the law is slow too (its start and end): the uniform ones and, inside those
    # that last over 2 COLUMN_PERIOD, one every COLUMN_PERIOD of the averaged law, so each ramp
    # of s̈ is held by many constant-s̈ segments.
    every = max(int(round(COLUMN_PERIOD / dt)), 1)
    extra = np.clip(mean[::every], 0.0, 1.0)
    between = np.clip(np.searchsorted(trajectory.s, extra, side="right") - 1, 0, trajectory.s.size - 2)
    slow = np.interp(trajectory.s, mean, np.maximum(rate, 0.0))
    seconds = 2.0 * np.diff(trajectory.s) / np.maximum(slow[1:] + slow[:-1], 1e-12)
    columns = np.union1d(trajectory.s, extra[seconds[between] > 2.0 * COLUMN_PERIOD])
    columns = columns[np.r_[True, np.diff(columns) > 1e-12]]
    columns[-1] = 1.0
    sd = np.interp(columns, mean, np.maximum(rate, 0.0))
    sd[0] = sd[-1] = 0.0
    sd[1:-1] = np.maximum(sd[1:-1], 1e-9)
    return Trajectory(trajectory.path, columns, sd)
