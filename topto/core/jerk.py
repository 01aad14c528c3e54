r"""Jerk-limited time laws: a time law's path position averaged over a window in time.

A grid or reachability time law has a constant s̈ between its columns, so each step of s̈ is
an infinite jerk ``q' Δs̈ δ(t)``: the servo answers it with a torque spike. Averaging the
law's path position over a window ``W`` in time,

.. math::
    s_W(t) = \frac1W \int_{t-W}^{t} s(\tau)\,d\tau,\quad
    \dot s_W = \frac{s(t) - s(t-W)}{W},\quad
    \ddot s_W = \frac{\dot s(t) - \dot s(t-W)}{W},\quad
    \dddot s_W = \frac{\ddot s(t) - \ddot s(t-W)}{W},

gives a law whose s̈ is continuous and piecewise linear in time, with ``|s⃛| ≤ Δs̈ / W``;
it starts and ends at rest with s̈ = 0 and lasts ``T + W``. :class:`AveragedLaw` evaluates it
exactly at any time (no resampling), so a jerk found within its limit at a fine period holds
at every coarser one: a finite difference of q̈ over a period is the mean of q⃛ over it.

:func:`jerk_limited` finds the shortest window that brings every joint's jerk
``q⃛ = q' s⃛ + 3 q'' ṡ s̈ + q''' ṡ³`` within its limit, measured as finite differences of q̈
at :data:`CHECK_PERIOD`. Averaging mixes states, so the averaged law is checked against the
constraint rows (where the plan itself was allowed further, as far as the plan went, at the
same s); where it goes over, or where no window is enough (the ``q''`` and ``q'''`` terms do
not shrink with W), the plan is slowed as a whole: slowing by k scales s̈ and ṡ² by 1/k², which
every row allows, and the jerk by 1/k³.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np

from topto.core.constraints import ConstraintSet
from topto.core.errors import LearningError
from topto.core.trajectory import Trajectory, TrajectorySample

__all__ = ["AveragedLaw", "jerk_limited", "jerk_of", "jerk_ratio", "jerk_ratios", "jerk_excess",
           "row_ratios", "by_point", "shortest_window", "end_window", "clip_peaks", "clipped", "verified",
           "CHECK_PERIOD", "JERK_MARGIN", "ROW_PERIOD", "FINAL_PERIOD", "MIN_WINDOW"]

#: Period of the planning check of jerk [s]: a tenth of a 1 kHz controller's, so that each
#: period's mean of q⃛ is close to its largest value (the check at any coarser period is then
#: within it too, a mean over a longer span).
CHECK_PERIOD = 1e-4
#: Part of each jerk limit the planned law keeps free [-] (the check's mean over 0.1 ms
#: may miss a little of a peak).
JERK_MARGIN = 0.01
#: Period at which the averaged law is checked against the constraint rows while it is planned [s].
ROW_PERIOD = 2.5e-4
#: Period of the final check of every averaged law, rows and jerk [s]: the shortest control
#: period topto takes (what lies between two of its samples is bounded from their difference).
FINAL_PERIOD = 1e-5
#: Shortest averaging window [s] (shorter ones lose digits in the difference of two integrals).
MIN_WINDOW = 1e-6
#: Bisection steps on the window (a relative precision of about 1e-3).
WINDOW_STEPS = 14
#: Longest window tried, × the plan's T [-]: beyond it the plan is slowed instead.
MAX_WINDOW = 0.5
#: Most slowings of the plan before giving up.
SLOWINGS = 12


@dataclasses.dataclass(frozen=True, eq=False)
class AveragedLaw(Trajectory):
    """``plan``'s path position averaged over ``window`` seconds in time (module docstring).

    Its columns ``s`` are the plan's and ``sd`` the averaged law's ṡ where it passes them (for
    the phase plane, the grid maps and anything that reads a law by its columns); :meth:`at`
    evaluates the law itself. Build it with :meth:`of`.

    Attributes:
        plan: The time law averaged, from rest to rest.
        window: Averaging window W [s], > 0.
    """

    plan: Trajectory | None = None
    window: float = 0.0

    @classmethod
    def of(cls, plan: Trajectory, window: float) -> "AveragedLaw":
        """The law ``plan`` averaged over ``window`` [s] (> 0)."""
        window = float(window)
        if not (window > 0.0 and np.isfinite(window)):
            raise ValueError(f"averaging window must be > 0, got {window}")
        if window < MIN_WINDOW:
            raise ValueError(f"averaging window must be ≥ {MIN_WINDOW:g} s, got {window:g}")
        if plan.moving_ends:
            raise ValueError("an average in time starts and ends at rest: it takes no law that starts or ends moving")
        times = _column_times(plan, window)
        sd = _plan_state(plan, times)[1] - _plan_state(plan, times - window)[1]        # ṡ_W = Δs / W
        sd = np.maximum(sd / window, 1e-12)
        sd[0] = sd[-1] = 0.0
        law = cls(plan.path, plan.s, sd, plan, window)
        law.__dict__["_times"] = times          # the cached property's value, found already
        return law

    @cached_property
    def _times(self) -> np.ndarray:
        assert self.plan is not None
        return _column_times(self.plan, self.window)

    @property
    def knot_times(self) -> np.ndarray:
        """Time at which the averaged law passes each column, shape ``(N,)`` [s]."""
        return self._times

    @property
    def segment_dt(self) -> np.ndarray:
        """Time the averaged law takes between two columns, shape ``(N−1,)`` [s]."""
        return np.diff(self._times)

    @property
    def duration(self) -> float:
        """T of the plan + the window [s]."""
        return float(self._times[-1])

    def slowed(self, factor: float) -> "AveragedLaw":
        """The same law in a time ``factor`` (≥ 1) times slower: its plan's ṡ / factor, the window
        × factor (row values × 1/factor², jerk × 1/factor³)."""
        assert self.plan is not None
        return AveragedLaw.of(_slowed(self.plan, factor), self.window * factor)

    def states_at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """``(ṡ, s̈)`` of the averaged law itself where it passes the increasing points ``s``."""
        assert self.plan is not None
        sample = self.at(_column_times(self.plan, self.window, np.asarray(s, dtype=float)))
        return sample.sd, sample.sdd

    def at(self, t) -> TrajectorySample:
        """The averaged law at the times ``t`` [s] (after its end: at rest at the end of the path)."""
        assert self.plan is not None
        t = np.asarray(t, dtype=float)
        w = self.window
        now, before = _plan_state(self.plan, t), _plan_state(self.plan, t - w)
        s = np.clip((now[0] - before[0]) / w, 0.0, 1.0)
        sd = np.maximum((now[1] - before[1]) / w, 0.0)
        sdd = (now[2] - before[2]) / w
        after = t >= self.duration
        s, sd, sdd = np.where(after, 1.0, s), np.where(after, 0.0, sd), np.where(after, 0.0, sdd)
        q, dq, ddq = self.path.derivatives(s)
        seg = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self.s.size - 2)
        return TrajectorySample(t=t, s=s, sd=sd, sdd=sdd, q=q, qd=dq * sd[:, None],
                                qdd=dq * sdd[:, None] + ddq * (sd ** 2)[:, None], segment=seg)


def _plan_state(plan: Trajectory, t: np.ndarray):
    """``(∫s, s, ṡ, s̈)`` of ``plan`` at the times ``t`` [s]: at rest at s = 0 before 0, at s = 1
    after T (``∫s`` from time 0 on, in [s])."""
    t = np.asarray(t, dtype=float)
    knots, seg_dt = plan.knot_times, plan.segment_dt
    u = plan.segment_sdd
    s0, v0 = plan.s[:-1], plan.sd[:-1]
    area = np.concatenate([[0.0], np.cumsum(s0 * seg_dt + 0.5 * v0 * seg_dt ** 2 + u * seg_dt ** 3 / 6.0)])
    total = knots[-1]
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, plan.s.size - 2)
    tau = np.clip(t - knots[k], 0.0, seg_dt[k])
    s = plan.s[k] + v0[k] * tau + 0.5 * u[k] * tau ** 2
    integral = area[k] + plan.s[k] * tau + 0.5 * v0[k] * tau ** 2 + u[k] * tau ** 3 / 6.0
    sd = v0[k] + u[k] * tau
    before, after = t <= 0.0, t >= total
    integral = np.where(before, 0.0, np.where(after, area[-1] + (t - total), integral))
    s = np.where(before, 0.0, np.where(after, 1.0, s))
    sd = np.where(before | after, 0.0, sd)
    sdd = np.where(before | after, 0.0, u[k])
    return integral, s, sd, sdd


def _column_times(plan: Trajectory, window: float, points: np.ndarray | None = None) -> np.ndarray:
    """When the averaged law passes each of the plan's columns (or ``points``, increasing from 0
    to 1) [s]: its s (which never decreases) interpolated at a fine period, then two Newton steps
    on the law's own s."""
    targets = plan.s if points is None else np.asarray(points, dtype=float)
    total = plan.duration + window
    t = np.linspace(0.0, total, int(np.clip(total / 5e-5, 2000, 200_000)) + 1)

    def position(at):
        return (_plan_state(plan, at)[0] - _plan_state(plan, at - window)[0]) / window

    s = np.maximum.accumulate(position(t))
    keep = np.r_[True, np.diff(s) > 0]
    times = np.interp(targets, s[keep], t[keep])
    for _ in range(2):
        rate = (_plan_state(plan, times)[1] - _plan_state(plan, times - window)[1]) / window
        step = np.where(rate > 1e-9, (targets - position(times)) / np.maximum(rate, 1e-9), 0.0)
        times = np.clip(times + np.clip(step, -total / t.size, total / t.size), 0.0, total)
    times = np.where(targets <= 0.0, 0.0, np.where(targets >= 1.0, total, times))
    return np.maximum.accumulate(times)


def jerk_of(sample: TrajectorySample) -> np.ndarray:
    """Joint jerk as finite differences of the sampled q̈, shape ``(K, dof)`` [rad/s³].

    Row k is ``(q̈_k − q̈_{k−1}) / (t_k − t_{k−1})``; the robot is at rest before the first
    sample, one period earlier (a law that starts with q̈ ≠ 0 makes a jump there)."""
    t, qdd = sample.t, sample.qdd
    if t.size == 0:
        return np.zeros_like(qdd)
    period = float(t[1] - t[0]) if t.size > 1 else 1e-3
    before = np.vstack([np.zeros((1, qdd.shape[1])), qdd[:-1]])
    steps = np.r_[period, np.diff(t)]
    return (qdd - before) / steps[:, None]


def jerk_ratios(trajectory: Trajectory, jerk, period: float = CHECK_PERIOD) -> tuple[np.ndarray, np.ndarray]:
    """``(s, r)`` at every sample of ``trajectory`` at ``period`` [s]: where it is and its largest
    ``|q⃛_i| / J_i`` there (finite differences of q̈), each ``(K,)``."""
    sample = trajectory.sample(period)
    ratio = np.abs(jerk_of(sample)) / np.asarray(jerk, dtype=float)
    return sample.s, ratio.max(axis=1) if ratio.size else np.zeros(sample.t.size)


def by_point(law: AveragedLaw, at: np.ndarray, values: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The largest of ``values`` (taken where ``law`` is at ``at``) over each segment of the
    uniform points ``s``, widened by the path length the window spans (half of it each side: the
    average at a point mixes the plan's states that far away), shape ``(P − 1,)``."""
    index = np.clip((at * (s.size - 1)).astype(np.int64), 0, s.size - 2)
    worst = np.zeros(s.size - 1)
    np.maximum.at(worst, index, values)
    assert law.plan is not None
    reach = int(np.ceil(0.5 * law.window * float(law.plan.sd.max(initial=0.0)) * (s.size - 1))) + 1
    widened = worst.copy()
    for k in range(1, min(reach, s.size - 1) + 1):
        widened[k:] = np.maximum(widened[k:], worst[:-k])
        widened[:-k] = np.maximum(widened[:-k], worst[k:])
    return widened


def jerk_excess(law: AveragedLaw, jerk, s: np.ndarray) -> np.ndarray:
    """Largest jerk ratio of ``law`` (its limits less :data:`JERK_MARGIN`) over each segment of the
    uniform points ``s``, widened as :func:`by_point` does."""
    at, ratio = jerk_ratios(law, np.asarray(jerk, dtype=float) * (1.0 - JERK_MARGIN))
    return by_point(law, at, ratio, s)


def shortest_window(plan: Trajectory, jerk) -> float:
    """The shortest window [s] over which ``plan`` averaged keeps ``jerk`` (less :data:`JERK_MARGIN`),
    or the longest tried (:data:`MAX_WINDOW` × T) when none does."""
    return _shortest_window(plan, np.asarray(jerk, dtype=float) * (1.0 - JERK_MARGIN))[0]


def clip_peaks(plan: Trajectory, window: float, jerk) -> Trajectory:
    """``plan`` with each peak of its ṡ whose reversal of s̈ (from speeding up to slowing down)
    needs a longer window than ``window`` [s] cut flat: ṡ held (s̈ = 0) for ``window`` between the
    two, so that each half of the reversal needs half as much. A time-optimal law reverses s̈ at
    every peak below the velocity limits (pick-and-place: +14.7 → −16.5 1/s², 19 ms of
    averaging, twice the start's); held for 10 ms its peak is about 0.3 ms slower.

    The held ṡ is below the plan's, and s̈ = 0 there: within the velocity rows, and the
    averaged law is checked against every row afterwards."""
    jerk = np.asarray(jerk, dtype=float) * (1.0 - JERK_MARGIN)
    s, x = plan.s, plan.sd ** 2
    u = plan.segment_sdd
    peaks = np.flatnonzero((u[:-1] > 0.0) & (u[1:] < 0.0)) + 1          # columns where s̈ reverses
    if peaks.size == 0:
        return plan
    need = np.max(np.abs(plan.path.dq(s[peaks])) * (u[peaks - 1] - u[peaks])[:, None] / jerk, axis=1)
    for at in plan.s[peaks[need > window]]:
        k = int(np.searchsorted(s, at))                 # the peak's column (columns were added before it)
        left, right = _peak_run(x, k)

        lo, hi = max(x[left], x[right]), x[k]
        if hi <= lo:
            continue
        for _ in range(40):
            cap = 0.5 * (lo + hi)
            s1, s2 = _plateau(s, x, u, left, k, right, cap)
            lo, hi = (lo, cap) if (s2 - s1) / np.sqrt(cap) < 1.05 * window else (cap, hi)
        cap = lo
        s1, s2 = _plateau(s, x, u, left, k, right, cap)
        if (s2 - s1) / np.sqrt(cap) < window:
            continue                      # the run around the peak is too short to hold ṡ that long
        columns = np.union1d(s, [s1, s2])
        xs = np.interp(columns, s, x)
        held = (columns >= s1) & (columns <= s2)
        xs[held] = np.minimum(xs[held], cap)
        s, x = columns, xs
        u = np.diff(x) / (2.0 * np.diff(s))
    if s is plan.s:
        return plan
    sd = np.sqrt(np.maximum(x, 0.0))
    sd[0] = sd[-1] = 0.0
    sd[1:-1] = np.maximum(sd[1:-1], 1e-9)
    return Trajectory(plan.path, s, sd)


def _plateau(s, x, u, left: int, k: int, right: int, cap: float) -> tuple[float, float]:
    """``(s1, s2)``: where ``x`` (linear per segment, slope ``2u``) falls to ``cap`` on each side of
    its peak at column ``k``, within the run ``left … right`` that rises to it and falls after it."""
    i = int(np.clip(left + int(np.searchsorted(x[left:k + 1], cap)), left + 1, k))
    j = int(np.clip(k + int(np.searchsorted(-x[k:right + 1], -cap)), k, max(right - 1, k)))
    s1 = s[i - 1] + (cap - x[i - 1]) / (2.0 * u[i - 1]) if u[i - 1] > 0 else s[i - 1]
    s2 = s[j] + (cap - x[j]) / (2.0 * u[j]) if u[j] < 0 else s[j]
    return float(np.clip(s1, s[left], s[k])), float(np.clip(s2, s[k], s[right]))


def _peak_run(x: np.ndarray, k: int) -> tuple[int, int]:
    """The columns ``(left, right)`` between which ``x`` rises to its peak at ``k`` and falls after it."""
    left = k
    while left > 0 and x[left - 1] < x[left]:
        left -= 1
    right = k
    while right < x.size - 1 and x[right + 1] < x[right]:
        right += 1
    return left, right


def end_window(plan: Trajectory, jerk) -> float:
    """The window [s] the jumps of ``plan``'s s̈ at its start and end (from and to rest) need:
    ``max_i |q'_i| |s̈| / J_i`` there (less :data:`JERK_MARGIN`), the least any average from rest
    has (with the path's other jerk terms, zero at rest)."""
    jerk = np.asarray(jerk, dtype=float) * (1.0 - JERK_MARGIN)
    dq = plan.path.dq(np.array([0.0, 1.0]))
    u = plan.segment_sdd[[0, -1]]
    return float(np.max(np.abs(dq) * np.abs(u)[:, None] / jerk))


def jerk_ratio(trajectory: Trajectory, jerk, period: float = CHECK_PERIOD) -> float:
    """Largest ``|q⃛_i| / J_i`` of ``trajectory`` sampled at ``period`` [s] (finite differences)."""
    jerk = np.asarray(jerk, dtype=float)
    sample = trajectory.sample(period)
    return float(np.max(np.abs(jerk_of(sample)) / jerk, initial=0.0))


def row_ratios(constraints: ConstraintSet, sample: TrajectorySample, plan: Trajectory | None = None) -> np.ndarray:
    """Largest row ratio (value / bound on its side; ≤ 1: inside) at each of ``sample``'s states,
    shape ``(K,)``; with ``plan``, each row's bounds widened to the value ``plan`` itself takes at
    the same s (the plan was allowed that far there)."""
    rows = constraints.rows(sample.s)
    value = rows.a * sample.sdd[:, None] + rows.b * (sample.sd ** 2)[:, None]
    upper, lower = rows.upper, rows.lower
    if plan is not None:
        seg = np.clip(np.searchsorted(plan.s, sample.s, side="right") - 1, 0, plan.s.size - 2)
        x0, x1 = plan.sd[seg] ** 2, plan.sd[seg + 1] ** 2
        lam = (sample.s - plan.s[seg]) / np.diff(plan.s)[seg]
        own = rows.a * plan.segment_sdd[seg][:, None] + rows.b * (x0 + lam * (x1 - x0))[:, None]
        upper, lower = np.maximum(upper, own), np.minimum(lower, own)
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(value > 0, value / upper, 0.0)
        lo = np.where(value < 0, value / lower, 0.0)
    ratio = np.nan_to_num(np.maximum(up, lo), nan=np.inf, posinf=np.inf)
    return ratio.max(axis=1) if ratio.shape[1] else np.zeros(sample.t.size)


def _row_excess(constraints: ConstraintSet, law: Trajectory, plan: Trajectory) -> float:
    """Largest row ratio of ``law`` sampled at :data:`ROW_PERIOD`, the bounds widened to ``plan``'s own values."""
    return float(row_ratios(constraints, law.sample(ROW_PERIOD), plan).max(initial=0.0))


def _bound_between(ratio: np.ndarray) -> np.ndarray:
    """A bound of a sampled ratio between its samples: the larger neighbour and half their step
    (a value with a kink between two samples rises at most that much past them)."""
    if ratio.size < 2:
        return ratio
    step = np.abs(np.diff(ratio))
    return np.maximum(ratio[:-1], ratio[1:]) + 0.5 * step


def verified(law: AveragedLaw, jerk, constraints: ConstraintSet | None = None,
             plan: Trajectory | None = None) -> AveragedLaw:
    """``law`` slowed as a whole until its rows (widened to ``plan``'s own values, as in
    :func:`row_ratios`) hold between every two samples at :data:`FINAL_PERIOD`
    (:func:`_bound_between`: row values are continuous) and its jerk at them: the planning checks
    sample every 0.25 and 0.1 ms, a plant's check may sample every 10 µs, between them."""
    jerk = np.asarray(jerk, dtype=float)
    for _ in range(SLOWINGS):
        sample = law.sample(FINAL_PERIOD)
        rows = 0.0 if constraints is None else float(_bound_between(row_ratios(constraints, sample, plan)).max(
            initial=0.0))
        # Jerk steps where s⃛ does (no bound between samples): a difference over any period is a
        # mean of q⃛ over it, within the values on either side of such a step, which these are.
        jerks = float((np.abs(jerk_of(sample)) / jerk).max(initial=0.0))
        if not np.isfinite(rows):
            raise LearningError("the averaged trajectory leaves a row that allows rest only")
        if rows <= 1.0 and jerks <= 1.0:
            return law
        law = law.slowed(max(np.sqrt(max(rows, 1.0)), max(jerks, 1.0) ** (1.0 / 3.0)) * (1.0 + 1e-9))
    raise LearningError("the averaged trajectory stays over its limits between samples however slow")


def _slowed(plan: Trajectory, factor: float) -> Trajectory:
    """``plan`` taking ``factor`` times as long (ṡ / factor)."""
    return Trajectory(plan.path, plan.s, plan.sd / factor)


def jerk_limited(plan: Trajectory, jerk, constraints: ConstraintSet | None = None, clip: bool = True) -> AveragedLaw:
    """``plan`` averaged over the shortest window (and slowed as little as needed) that keeps it
    within ``jerk`` and ``constraints``' rows: the law to run.

    Two candidates, the faster kept: the plan averaged over the window it needs as it is, and
    the plan with its peaks held (:func:`clipped`) averaged over the window its start and end need.

    Args:
        plan: A time law from rest to rest.
        jerk: Per-joint jerk limits [rad/s³], shape ``(dof,)``.
        constraints: Rows the averaged law must keep (None: only the jerk is checked), where the
            plan itself was within them (:func:`row_ratios` with the plan).
        clip: Try the plan with its peaks held (it has more columns than the plan: not for a grid
            law whose columns a marking update reads).

    Raises:
        LearningError: no window and slowing within :data:`SLOWINGS` steps is enough (a path whose
            q'' jumps needs ṡ → 0 there).
    """
    jerk = np.asarray(jerk, dtype=float)
    best = _whole(plan, jerk, constraints)
    held = clipped(plan, jerk) if clip else None
    if held is not None:
        law = _rows_kept(AveragedLaw.of(*held), constraints, plan)
        if law.duration < best.duration:
            best = law
    return verified(best, jerk * (1.0 - JERK_MARGIN / 2), constraints, plan)


def _whole(plan: Trajectory, jerk: np.ndarray, constraints: ConstraintSet | None) -> AveragedLaw:
    """``plan`` averaged over the shortest window that keeps ``jerk`` (slowed where none does),
    then slowed as a whole while its rows are over."""
    limit = jerk * (1.0 - JERK_MARGIN)
    factor = 1.0
    for _ in range(SLOWINGS):
        slow = _slowed(plan, factor)
        window, worst = _shortest_window(slow, limit)
        if worst <= 1.0:
            return _rows_kept(AveragedLaw.of(slow, window), constraints, plan)
        factor *= min(max(worst ** (1.0 / 3.0), 1.01), 4.0)         # the q″ and q‴ terms of jerk ∝ 1/k³
    raise LearningError(f"no averaging window keeps the trajectory within its jerk limits, even "
                        f"{factor:.3g} times slower (is the path's curvature continuous?)")


def _rows_kept(law: AveragedLaw, constraints: ConstraintSet | None, plan: Trajectory) -> AveragedLaw:
    """``law`` slowed as a whole (the same law in a slower time: ṡ / k, window × k) while it goes
    over ``constraints``' rows where ``plan`` did not (row values × 1/k², jerk × 1/k³)."""
    if constraints is None:
        return law
    for _ in range(SLOWINGS):
        excess = _row_excess(constraints, law, plan)
        if not np.isfinite(excess):
            raise LearningError("the averaged trajectory leaves a row that allows rest only")
        if excess <= 1.0:
            return law
        law = law.slowed(np.sqrt(excess) * (1.0 + 1e-6))
    raise LearningError("the averaged trajectory stays over its constraint rows however slow")


def clipped(plan: Trajectory, jerk) -> tuple[Trajectory, float] | None:
    """``(plan with its peaks held, window)``: the least window from :func:`end_window` on for which
    the held plan's jerk is within ``jerk`` (less :data:`JERK_MARGIN`), each try's peaks held for
    its own window (an average longer than a hold overlaps its two ramps); None when no peak
    needs holding, or no window below the one the plan needs as it is does."""
    jerk = np.asarray(jerk, dtype=float)
    window = end_window(plan, jerk)
    if not window > 0.0:
        return None
    held = clip_peaks(plan, window, jerk)
    if held is plan:
        return None
    full = shortest_window(plan, jerk)
    for _ in range(8):
        ratio = jerk_ratio(AveragedLaw.of(held, window), jerk * (1.0 - JERK_MARGIN))
        if ratio <= 1.0:
            return held, window
        window *= max(ratio, 1.01)
        if window >= full:
            return None
        held = clip_peaks(plan, window, jerk)
    return None


def _shortest_window(plan: Trajectory, jerk: np.ndarray) -> tuple[float, float]:
    """The shortest window (bisection) that brings the averaged ``plan``'s jerk within ``jerk``,
    and its jerk ratio; the longest tried and its ratio when none does."""
    longest = MAX_WINDOW * plan.duration
    hi = min(1e-3, longest)
    ratio = jerk_ratio(AveragedLaw.of(plan, hi), jerk)
    while ratio > 1.0 and hi < longest:
        hi = min(2.0 * hi, longest)
        ratio = jerk_ratio(AveragedLaw.of(plan, hi), jerk)
    if ratio > 1.0:
        return hi, ratio
    lo = MIN_WINDOW if hi <= 1e-3 else 0.5 * hi
    best = ratio
    for _ in range(WINDOW_STEPS):
        mid = 0.5 * (lo + hi)
        if mid <= MIN_WINDOW:
            break
        r = jerk_ratio(AveragedLaw.of(plan, mid), jerk)
        if r <= 1.0:
            hi, best = mid, r
        else:
            lo = mid
    return hi, best
