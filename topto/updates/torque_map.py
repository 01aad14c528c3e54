r"""Step 2 that learns the path's torque map from every measured sample (DESIGN.md §2, "Beyond the paper").

Along a fixed path every joint's torque of a rigid arm with friction is

.. math::  \tau_j = a_j(s)\,\ddot s + b_j(s)\,\dot s^2 + v_j\,\dot q_j + f_j \tanh(\dot q_j / \epsilon) + c_j(s)

with ``q̇_j = q′_j(s) ṡ``: ``a`` the inertia the path sees (rotor included), ``b`` the
centripetal and Coriolis terms, ``v`` viscous and ``f`` Coulomb friction, ``c`` gravity and a
sensor's bias. ``a, b, c`` are smooth unknown functions of s, written on hat functions;
every control sample of every run is one linear equation in their coefficients.
:class:`~topto.updates.torque_fit.TorqueMap` fits them by Bayesian least squares (a Gaussian prior on
each term's size and on its roughness along s), so the fit also says how uncertain it is
where the runs have not been. ``prior="nominal"`` fits the difference from the nominal
model's ``a, b, g`` instead (the model is the prior mean); ``prior="none"`` uses no
dynamic model at all.

The fit becomes torque rows linear in (s̈, ṡ²) (:class:`TorqueMapConstraints`), kept inside
each limit by a margin: ``confidence`` × the fit's standard deviation at the planned states,
plus the servo's *transients*: a torque map holds the torque the reference takes, but the drive
follows the reference with a tracking error, and what it measures is that torque less the arm's
inertia × the error's acceleration (up to 1.3 × a wrist's limit on a 3 kg payload). Where the
runs tell the closed loop (:class:`~topto.updates.closed_loop.ClosedLoop`: the drive's
feedforward and gains, the arm's coupled inertia, all fitted from the measured torques and
positions), the transient is predicted for the plan itself and kept as margin, 30% of it again
(:data:`TRANSIENT_DOUBT`), and the larger of the largest error that prediction makes on any run
so far near each s and what the loop fitted *before* the newest plan missed on it; elsewhere
the margin is the largest residual any run measured near each s. Where the runs measured a
tracking error, each plan is also solved averaged over ``smooth`` seconds in time
(:func:`~topto.core.topp.smoothed`, checked against the rows), so that s̈ ramps instead of
stepping and the servo's transients stay small, and the faster of the two plans is kept.
Viscous friction is bounded as in :class:`~topto.baselines.model.TorqueConstraints` (tangent at
the planned ṡ, chord to the kinematic maximum). After a clean run, the plan is also sought on
the segment from that run towards the plan solved with the margins at its states (the faster
of the two at each s), checked sample by sample (:meth:`TorqueMapUpdate._towards`): re-solving
with the margins at each new plan's states only grows them. A speed-independent torque that alone exceeds a limit is
reported at once (joint and s): no time law can follow that path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from topto.core.checks import check_number
from topto.core.constraints import LIMIT_MARGIN, KinematicConstraints, LinearRows
from topto.core.errors import ConfigError, InfeasiblePath, LearningError
from topto.core.jerk import JERK_MARGIN, ROW_PERIOD, AveragedLaw, jerk_limited, jerk_ratio, row_ratios, verified
from topto.core.problem import PhaseProblem, boundary_velocities
from topto.core.topp import TIGHTENINGS, time_optimal
from topto.core.trajectory import Trajectory
from topto.robots.robot import path_torque_terms
from topto.updates.base import Change, Run, Update, UpdateContext
from topto.updates.closed_loop import ClosedLoop, tracking_error
from topto.updates.torque_fit import KNOTS, Samples, TorqueMap, coulomb_columns, hat_basis

__all__ = ["TorqueMap", "TorqueMapConstraints", "TorqueMapUpdate", "PRIORS", "KNOTS", "hat_basis"]

#: What the fit starts from: nothing (model-free) or the nominal URDF model.
PRIORS = ("none", "nominal")
#: Half-width in s of the neighbourhood whose residuals set each point's margin [-].
RESIDUAL_WINDOW = 0.02
#: Least half-width in s of the neighbourhood whose predicted transient sets each point's
#: margin [-]: the prediction is for the plan itself, so only the samples next to the point.
TRANSIENT_WINDOW = 1e-3
#: Half-width in s of the neighbourhood whose misses of the closed loop's prediction on the runs
#: set each point's margin [-] (what the loop misses is local: a Coulomb step at the start, 26% of
#: an elbow's limit for 4 ms, held over 0.02 in s cost 2% in T).
MISS_WINDOW = 0.01
#: Time around each sample over which a miss of the closed loop sets margins [s]: the s its
#: reference covers in that time, never more than :data:`MISS_WINDOW` (where a run was slow, a
#: miss stays near where it was measured).
MISS_TIME = 0.01
#: Fraction of a predicted transient added to it as margin [-]: the inertia a few runs fit is off
#: by 14–39% of its entries (cosine, 3 kg payload, two runs), and the next plan takes the whole
#: margin it is given (0: three payload cases 1.5–5% over on the second and third plan; 0.15: 1–3%
#: over; 0.3: at most the first fitted plan over, by at most 4%, each run after it better).
TRANSIENT_DOUBT = 0.3
#: Fraction of each torque limit the rows always leave for motion [-].
ROOM = 0.05
#: Most solves spent placing the margins at the plan's own states.
MARGIN_ITERATIONS = 8
#: Halvings of the step from a clean run towards a faster plan (:meth:`TorqueMapUpdate._towards`).
BISECTIONS = 7
#: Points along s at which margins and reference states are held.
MARGIN_POINTS = 2001
#: Hat functions per term of the closed loop's maps: its inertia term holds the transients, so
#: the maps can follow the path's torques closely (fitted to the true torques of the payload's
#: cosine, 12 knots leave 7.7% of the elbow's limit rms, 24 knots 0.6%, 40 knots 0.2%; but 40
#: knots fitted to one run are so unsure of other speeds that the next plan is 2.3× the oracle's T).
LOOP_KNOTS = 24
#: Default time window a plan is also tried averaged over [s] (a 25 Hz servo's transients after a
#: step of s̈ last ~40 ms; a 20 ms ramp cuts a 3 kg payload's wrist transient from 1.33 to
#: 0.62 of its limit for +0.7% in T).
SMOOTH = 0.02


class TorqueMapConstraints(KinematicConstraints):
    """The kinematic rows and one pair of torque rows per joint from a :class:`TorqueMap`.

    Args:
        path, velocity, acceleration, torque: The path and its limits.
        torque_map: The fit.
        reference: ``(s, ṡ)`` of the time law the margins and the viscous tangent are taken at.
        margin_up, margin_down: Margins below the upper and above the lower limit on the points
            ``reference[0]``, each ``(P, dof)`` [N·m].
        smooth: Window the time law on these rows is averaged over [s] (:meth:`time_law`).
        jerk: Per-joint jerk limits [rad/s³] the time law keeps (None: none); they set its
            averaging window instead of ``smooth`` (:func:`_solved`).
        boundary: ṡ at s = 0 and s = 1 [1/s] of the time law on these rows (:attr:`UpdateContext.boundary`).
    """

    name = "torque-map"

    def __init__(self, path, velocity, acceleration, *, torque, torque_map: TorqueMap, reference,
                 margin_up, margin_down, smooth: float = 0.0, jerk=None, boundary=(0.0, 0.0)):
        super().__init__(path, velocity, acceleration)
        self.torque = np.asarray(torque, dtype=float)
        self.map = torque_map
        self.ref_s, self.ref_sd = (np.asarray(v, dtype=float) for v in reference)
        self.margin_up, self.margin_down = np.asarray(margin_up, float), np.asarray(margin_down, float)
        #: The time law the update planned on these rows (what the loop runs), if any.
        self.plan: Trajectory | None = None
        self.smooth = float(smooth)
        self.jerk = None if jerk is None else np.asarray(jerk, dtype=float)
        self.boundary = boundary_velocities(boundary)

    def time_law(self, path) -> Trajectory:
        """The time law to run on these rows: the update's plan, or the continuous solve smoothed."""
        if self.plan is not None and path is self.path:
            return self.plan
        return _solved(self, path, self.smooth, self.jerk)

    def _at(self, table: np.ndarray, s: np.ndarray) -> np.ndarray:
        return _at_points(self.ref_s, table, s)

    def torque_rows(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b_up, b_down, upper, lower, hold)`` at ``s``: ``lower ≤ a s̈ + b ṡ² ≤ upper``
        (``b`` differs between the two rows by the viscous bounds) and ``hold``, the torque the
        map says holding the path still takes plus its margin, above (+) or below (−) each limit."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        terms = self.map.terms(s)
        dq = self.path.dq(s)
        sd0 = np.maximum(np.interp(s, self.ref_s, self.ref_sd), 1e-3)
        with np.errstate(divide="ignore"):      # the velocity limits bound every feasible ṡ
            top = np.maximum(np.min(self.velocity / np.abs(dq), axis=1), sd0)
        visc = terms["viscous"] * dq                                    # × ṡ
        # Coulomb friction at the reference speed (its shapes through a reversal too).
        qd0, qdd0 = dq * sd0[:, None], self.path.ddq(s) * (sd0 ** 2)[:, None]
        coulomb = np.stack([coulomb_columns(qd0[:, j], qdd0[:, j]) @ terms["coulomb"][j]
                            for j in range(dq.shape[1])], axis=1)
        c = terms["c"] + coulomb
        # Upper row: an upper bound of visc·ṡ; lower row: a lower bound (tangent on the concave side).
        x0, root_top = (sd0 ** 2)[:, None], top[:, None]
        tangent_b, tangent_c = visc / (2 * np.sqrt(x0)), visc * np.sqrt(x0) / 2
        chord_b = visc / root_top
        b_up = terms["b"] + np.where(visc > 0, tangent_b, chord_b)
        c_up = c + np.where(visc > 0, tangent_c, 0.0)
        b_down = terms["b"] + np.where(visc < 0, tangent_b, chord_b)
        c_down = c + np.where(visc < 0, tangent_c, 0.0)
        limit = self.torque * (1.0 - LIMIT_MARGIN)
        upper = limit - c_up - self._at(self.margin_up, s)
        lower = -limit - c_down + self._at(self.margin_down, s)
        return terms["a"], b_up, b_down, upper, lower, c

    def rows(self, s) -> LinearRows:
        kinematic = super().rows(s)
        a, b_up, b_down, upper, lower, _ = self.torque_rows(s)
        # Where the map and its margins leave less than ROOM of a limit for motion, the rows keep
        # that much: the fit is least sure there, and the next run measures it (a path that cannot
        # be held at all is refused by the update, from what the runs measured).
        room = ROOM * self.torque
        upper, lower = np.maximum(upper, room), np.minimum(lower, -room)
        inf = np.full_like(a, np.inf)
        return LinearRows(a=np.hstack([kinematic.a, a, a]), b=np.hstack([kinematic.b, b_up, b_down]),
                          lower=np.hstack([kinematic.lower, -inf, lower]),
                          upper=np.hstack([kinematic.upper, upper, inf]))


class TorqueMapUpdate(Update):
    """``torque-map``: fit the path's torque map to every run so far and plan on its rows.

    Args:
        prior: ``none`` (model-free) or ``nominal`` (the nominal model is the fit's prior mean).
        confidence: Standard deviations of the fit kept as margin [-].
        improve: After a clean run, plan again with what it measured while that is predicted
            faster by more than this fraction [-] (0: stop at the first clean run). Each such
            run is checked sample by sample before it is sent; at 0.3% rather than 0.5% issue
            16's benchmark took 14 runs more over 72 cases, each 0.3–0.7% faster, all clean.
        smooth: Window each plan is also tried averaged over in time [s] (0: none), the faster
            plan kept, where the runs measured a tracking error (a plant that tracks exactly
            has no transients to spare).
        transients: Predict the servo's transients from the fitted closed loop (False: keep the
            largest residual measured near each s, the update's earlier rule).
    """

    name = "torque-map"
    continuous = True

    def __init__(self, prior: str = "none", confidence: float = 2.0, improve: float = 0.003,
                 smooth: float = SMOOTH, transients: bool = True):
        if prior not in PRIORS:
            raise ConfigError(f"update torque-map: prior must be one of {', '.join(PRIORS)}, got {prior!r}")
        self.prior = prior
        self.confidence = check_number(confidence, "confidence", 0.0, 10.0, where="update torque-map: ")
        self.improve_by = check_number(improve, "improve", 0.0, 0.5, where="update torque-map: ")
        self.smooth = check_number(smooth, "smooth", 0.0, 1.0, unit="s", where="update torque-map: ")
        if not isinstance(transients, bool):
            raise ConfigError(f"update torque-map: transients must be true or false, got {transients!r}")
        self.transients = transients
        self.context: UpdateContext | None = None

    def params(self) -> dict:
        return {"prior": self.prior, "confidence": self.confidence, "improve": self.improve_by, "knots": KNOTS,
                "smooth": self.smooth, "transients": self.transients, "loop_knots": LOOP_KNOTS}

    def prepare(self, context: UpdateContext) -> None:
        self.context = context

    def _nominal(self):
        if self.prior == "none":
            return None
        ctx = self._ctx()
        model = ctx.robot.model                 # the robot's nominal Pinocchio model
        data = model.createData()

        def terms(s):
            q, dq, ddq = ctx.path.derivatives(np.atleast_1d(np.asarray(s, dtype=float)))
            return path_torque_terms(model, data, q, dq, ddq)
        return terms

    def _ctx(self) -> UpdateContext:
        if self.context is None:
            raise ConfigError("update torque-map was not prepared with the plan's path and limits")
        return self.context

    def update(self, problem: PhaseProblem, history: Sequence[Run]) -> Change:
        return Change(constraints=self.constraints(history))

    def improve(self, problem: PhaseProblem, history: Sequence[Run]) -> Change | None:
        """After a clean run: the map refitted with it, if its plan is faster by more than
        ``improve``: the faster of the steps from the clean run (:meth:`_towards`) towards the
        plan solved with the margins at its states and towards the plan solved as after any run.
        Both are checked sample by sample: the second, run unchecked, went 1.8% over on
        pick-and-place (its rows' margins said clean; the samples' prediction, 8% over)."""
        if self.improve_by <= 0:
            return None
        evidence, clean = self._evidence(history), history[-1].trajectory
        try:
            resolved = [self._plan_on(evidence, history[-1])[1]]
        except LearningError:
            resolved = []        # no motion on the re-solved rows: the other step may still be taken
        step = self._towards(evidence, clean, also=resolved)
        if step is not None and step[1].duration < clean.duration * (1.0 - self.improve_by):
            return Change(constraints=step[0])
        return None

    def constraints(self, history: Sequence[Run]) -> TorqueMapConstraints:
        """The torque-map rows after the runs of ``history`` (a function of them alone)."""
        return self._rows_and_plan(history)[0]

    def _rows_and_plan(self, history: Sequence[Run]) -> tuple[TorqueMapConstraints, Trajectory]:
        """The rows after ``history`` and the continuous plan on them (solved while placing the
        margins); where that plan's sample at rest after its end is predicted over a limit, the
        plan whose margins at the path's end also hold that sample's transient."""
        evidence = self._evidence(history)
        result = self._plan_on(evidence, history[-1])
        if self._over_at_rest(evidence, result[1]):
            result = self._plan_on(evidence, history[-1], at_rest=True)
        return result

    def _over_at_rest(self, evidence: "_Evidence", law: Trajectory) -> bool:
        """Whether the control samples of ``law`` at rest after its end (:meth:`_excess`: the map's
        mean there, the servo's answer to the last step of s̈, its doubt, σ and the misses) are
        predicted over a limit. The rows bound the motion only; a plan after a violating run is
        not checked sample by sample, so its stop is checked here."""
        excess = self._excess(evidence, law)
        if excess is None:
            return False
        rest = np.arange(excess[0].size) * evidence.period >= law.duration
        return bool(rest.any() and max(excess[1][rest].max(), excess[2][rest].max()) > 0.0)

    def _evidence(self, history: Sequence[Run]) -> "_Evidence":
        """What the runs of ``history`` tell: the fit, the closed loop and the margins they measured."""
        ctx = self._ctx()
        runs = [run for run in history if run.measurement.t.size > 1]
        if not runs:
            raise LearningError(f"update torque-map: no run so far measured two samples (run {history[-1].k} "
                                f"stopped at its start), so there is nothing to fit")
        samples = Samples.of(runs)
        loop = self._loop(runs, samples)
        fit = loop.need if loop is not None else TorqueMap(ctx.path, ctx.torque, self._nominal()).fit(samples)
        s = np.linspace(0.0, 1.0, MARGIN_POINTS)
        measured = self._residual_margins(fit, samples, s)
        # The runs' control period: the closed loop's prediction samples as they did.
        period = float(np.median(np.diff(runs[-1].measurement.t)))
        up, down = measured if loop is None else self._unexplained(loop, runs, s, measured, period)
        if loop is not None:
            ahead = self._missed_ahead(runs, s, measured, period)
            up, down = np.maximum(up, ahead[0]), np.maximum(down, ahead[1])
        self._check_feasible(fit, samples, s)
        # Each window the plan may be averaged over, the fastest plan kept: smoothing costs about
        # its window in T, and pays only where the transients it removes were the margin.
        # With jerk limits every plan is averaged over the window they need instead.
        # A law with moving ends is not averaged (an average starts and ends at rest).
        averaged = ctx.jerk is None and ctx.boundary == (0.0, 0.0)
        windows = sorted({0.0, self.smooth}) if tracking_error(samples, ctx.path) and averaged else [0.0]
        return _Evidence(fit, loop, s, (up, down), measured, period, windows)

    def _plan_on(self, evidence: "_Evidence", newest: Run,
                 at_rest: bool = False) -> tuple[TorqueMapConstraints, Trajectory]:
        """The fastest of the plans averaged over each of the evidence's windows (:meth:`_margin_plan`)."""
        e = evidence
        best, failure = None, None
        for window in e.windows:
            try:
                result = self._margin_plan(e.fit, e.loop, newest.trajectory, e.s, e.misses, e.measured, e.period,
                                           window, at_rest)
            except LearningError as exc:
                failure = exc
                continue
            if best is None or result[1].duration < best[1].duration:
                best = result
        if best is None:
            assert failure is not None
            raise failure
        return best

    def _towards(self, evidence: "_Evidence", clean: Trajectory,
                 also: Sequence[Trajectory] = ()) -> tuple[TorqueMapConstraints, Trajectory] | None:
        """After the clean run of ``clean``: the fastest of the laws furthest from it towards the
        plan solved with the margins at its states, and towards each law of ``also``, whose
        torques, predicted sample by sample with their own margins (:meth:`_excess`), go over
        the limits nowhere more than the clean run's were predicted to near the same s (it
        measured clean there); None if no step does.

        Placing the margins at a plan's own states by solving again need not settle: each solve
        goes where the fit has not been and is slowed there, and the margins only grow (on
        pick-and-place after two runs, 0.70 s solved first, 0.91 s after eight solves, against
        0.73 s run clean). A law on the segment between two laws (ṡ² mixed, so s̈ too: the
        kinematic rows hold on the way) is checked on its own samples instead, and the largest
        step that holds is found by bisection."""
        ctx, e = self._ctx(), evidence
        if e.loop is None and len(e.windows) > 1:
            # The runs measured a tracking error that no fitted loop predicts: a step towards an
            # unsmoothed plan would bring back steps of s̈ the check cannot see the cost of.
            return None
        own = self._excess(e, clean)
        if own is None:
            return None
        # What the clean run is predicted over on each joint and side (it measured clean there)
        # is allowed there near it again; every margin point sees one of its samples.
        width = max(MISS_WINDOW, _transient_window(own[0], e.s))
        allowed = tuple(_window_extremes(own[0], side, e.s, width)[0] + 1e-3 for side in own[1:])
        ref = clean.states_at(e.s)
        std = e.fit.predict(e.s, ref[0], ref[1])[1]
        swing = self._transient_margins(e.loop, clean, e.s, e.measured, e.period)
        try:
            targets = [time_optimal(self._rows_at(e, ref[0], std, swing), ctx.path, jerk=ctx.jerk,
                                    boundary=ctx.boundary), *also]
        except LearningError:
            targets = list(also)
        steps = [self._between(e, clean, fast, allowed, envelope) for fast in targets
                 if _plan_of(fast).duration < _plan_of(clean).duration for envelope in (False, True)]
        found = [step for step in steps if step is not None]
        return min(found, key=lambda step: step[1].duration) if found else None

    def _between(self, evidence: "_Evidence", clean: Trajectory, fast: Trajectory, allowed,
                 envelope: bool = False) -> tuple[TorqueMapConstraints, Trajectory] | None:
        """The furthest step from ``clean`` towards ``fast`` (ṡ² mixed, to 1/2^:data:`BISECTIONS`)
        whose predicted excess at every control sample stays within ``allowed`` (upper and lower
        side, each ``(P, dof)`` on the margin points) there, with rows whose margins are placed
        at its own states; None if no step does.

        With ``envelope``, towards the faster of the two at each s (:func:`_upper_envelope`): where
        ``fast`` is the slower, its rows were solved with margins the clean run did not need
        (pick-and-place: the faster plan braked into the stop 3 ms longer than the clean run);
        without, a step also slows the law where the clean run was faster, which can be what
        lets it go further elsewhere (cosine/``mild``: 1.1% faster than the envelope's step)."""
        ctx, e = self._ctx(), evidence
        # Averaged laws (jerk limits) are mixed by their plans, and each mix is run averaged.
        clean_plan, fast_plan = (_plan_of(law) for law in (clean, fast))
        columns = _common_columns(clean_plan.s, fast_plan.s)
        slow_x = np.interp(columns, clean_plan.s, clean_plan.sd ** 2)
        fast_x = np.interp(columns, fast_plan.s, fast_plan.sd ** 2)
        if envelope:
            columns, slow_x, fast_x = _upper_envelope(columns, slow_x, fast_x)
        kinematic = KinematicConstraints(ctx.path, ctx.velocity, ctx.acceleration)
        # With jerk limits each mix is averaged over the shorter of the two laws' windows that keeps
        # them (their plans were drawn in to those windows, a mix's own would be the longest the
        # plan needs as it is), else over the window it needs.
        windows = sorted(law.window for law in (clean, fast) if isinstance(law, AveragedLaw))

        def law(step: float) -> Trajectory:
            mixed = Trajectory(ctx.path, columns, np.sqrt(np.maximum((1 - step) * slow_x + step * fast_x, 0.0)))
            if ctx.jerk is None:
                return mixed
            for window in windows:
                kept = AveragedLaw.of(mixed, window)
                if _within_jerk(kept, ctx.jerk, kinematic):
                    return verified(kept, np.asarray(ctx.jerk) * (1.0 - JERK_MARGIN / 2), kinematic, mixed)
            return jerk_limited(mixed, ctx.jerk, kinematic)

        def keeps(step: float) -> bool:
            excess = self._excess(e, law(step))
            return excess is not None and all(bool(np.all(side <= _at_points(e.s, bound, excess[0])))
                                              for side, bound in zip(excess[1:], allowed, strict=True))

        lo, hi = (1.0, 1.0) if keeps(1.0) else (0.0, 1.0)
        for _ in range(BISECTIONS if lo < 1.0 else 0):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if keeps(mid) else (lo, mid)
        if lo <= 0.0:
            return None
        plan = law(lo)
        ref = plan.states_at(e.s)
        std = np.maximum(*(e.fit.predict(e.s, ref[0], sdd)[1] for sdd in _both_sdd(plan, e.s)))
        swing = self._transient_margins(e.loop, plan, e.s, e.measured, e.period)
        constraints = self._rows_at(e, ref[0], std, swing)
        constraints.plan = plan
        return constraints, plan

    def _rows_at(self, evidence: "_Evidence", sd: np.ndarray, std: np.ndarray, swing) -> TorqueMapConstraints:
        """The rows with their margins placed at the speeds ``sd`` on the evidence's points:
        ``confidence`` × ``std``, the misses and the transient ``swing``, each side."""
        ctx, e = self._ctx(), evidence
        return TorqueMapConstraints(
            ctx.path, ctx.velocity, ctx.acceleration, torque=ctx.torque, torque_map=e.fit, reference=(e.s, sd),
            margin_up=self.confidence * std + e.misses[0] + swing[0],
            margin_down=self.confidence * std + e.misses[1] + swing[1], boundary=ctx.boundary)

    def _excess(self, evidence: "_Evidence", law: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(s, over_up, over_down)`` at every control sample of ``law``: how far the torque the
        closed loop predicts there (the map's mean and the servo's transient, :data:`TRANSIENT_DOUBT`
        of it again) with ``confidence`` × σ and the misses goes over each joint's upper and lower
        limit, as a fraction of the limit (≤ 0: inside), ``(K,)`` and twice ``(K, dof)``; None
        where the loop's prediction diverges. Sample by sample, not window by window: a window's
        largest transient beside the other side's mean at a switch of s̈ is a torque no sample
        measures."""
        ctx, e = self._ctx(), evidence
        if e.loop is None:
            t = np.arange(int(np.ceil(law.duration / e.period - 1e-9)) + 1) * e.period
            r = np.zeros((t.size, ctx.torque.size))
        else:
            predicted = e.loop.transients(law, e.period)
            if predicted is None:
                return None
            t, _, r = predicted
        # After its end the reference is at rest (s̈ = 0), as the plant runs it; the servo's
        # transient of the stop goes on.
        ref = law.at(t)
        mean, std = e.fit.predict(ref.s, ref.sd, ref.sdd)
        miss_up, miss_down = (_at_points(e.s, side, ref.s) for side in e.misses)
        tau, spare = mean + r, self.confidence * std
        up = tau + spare + miss_up + TRANSIENT_DOUBT * np.maximum(r, 0.0)
        down = -tau + spare + miss_down + TRANSIENT_DOUBT * np.maximum(-r, 0.0)
        return ref.s, up / ctx.torque - 1.0, down / ctx.torque - 1.0

    def _margin_plan(self, fit: TorqueMap, loop: ClosedLoop | None, reference: Trajectory, s: np.ndarray,
                     misses, measured, period: float, window: float,
                     at_rest: bool = False) -> tuple[TorqueMapConstraints, Trajectory]:
        """The rows and their plan averaged over ``window`` seconds, with margins placed at the
        plan's own states: ``confidence`` × σ of the fit, the predicted transient and ``misses``
        (what the prediction missed on the runs and on the newest plan before it ran, or the
        measured residuals), each side."""
        ctx = self._ctx()
        up, down = misses
        std = np.zeros((s.size, ctx.torque.size))
        swing_up, swing_down = np.zeros_like(std), np.zeros_like(std)
        constraints, plan = None, reference
        for _ in range(MARGIN_ITERATIONS):
            # Margins at the states the plan itself reaches: σ and the predicted transient there,
            # never less than before, until the plan's own are inside the margins it was solved
            # with (the margins only grow).
            ref = reference.states_at(s)
            here = fit.predict(s, ref[0], ref[1])[1]
            # The first solve has no plan of its own yet (the newest run's transients are not
            # the next plan's); its transients come in from the second.
            at_up, at_down = (np.zeros_like(std), np.zeros_like(std)) if constraints is None else \
                self._transient_margins(loop, reference, s, measured, period, at_rest)
            tolerance = 1e-3 * ctx.torque
            if constraints is not None and np.all(here <= std * (1 + 1e-3) + 1e-9 * ctx.torque) and \
                    np.all(at_up <= swing_up + tolerance) and np.all(at_down <= swing_down + tolerance):
                break
            trial = np.maximum(std, here)
            trial_up, trial_down = np.maximum(swing_up, at_up), np.maximum(swing_down, at_down)
            candidate = TorqueMapConstraints(
                ctx.path, ctx.velocity, ctx.acceleration, torque=ctx.torque, torque_map=fit,
                reference=(s, ref[0]), margin_up=self.confidence * trial + up + trial_up,
                margin_down=self.confidence * trial + down + trial_down, smooth=window, jerk=ctx.jerk,
                boundary=ctx.boundary)
            try:
                # A smoothed law: one solve while placing the margins (any excess of the average
                # slows it all); the rows' final plan draws the bounds in where it is over instead.
                reference = _solved(candidate, ctx.path, window, ctx.jerk,
                                    tightenings=1 if window > 0 else TIGHTENINGS)
            except LearningError:
                # Wider margins leave no motion: keep the last rows that did, unless they were
                # solved before the plan's transients were in them (the first, with a loop).
                if constraints is None or (loop is not None and not swing_up.any() and not swing_down.any()):
                    raise
                break
            candidate.plan = reference
            constraints, std, plan = candidate, trial, reference
            swing_up, swing_down = trial_up, trial_down
        assert constraints is not None
        if window > 0.0:
            plan = constraints.plan = _solved(constraints, ctx.path, window, ctx.jerk)
        return constraints, plan

    def _transient_margins(self, loop: ClosedLoop | None, trajectory: Trajectory, s: np.ndarray, measured,
                           period: float, at_rest: bool = False):
        """The servo's transient the closed loop predicts for ``trajectory`` on each side of the
        map, the largest between each point ``s`` and its neighbours (:func:`_transient_window`),
        × (1 + :data:`TRANSIENT_DOUBT`); with no loop none (the residuals measured are then in
        the misses), and the residuals ``measured`` where its prediction diverges; each
        ``(P, dof)`` [N·m]."""
        if loop is None:
            return np.zeros_like(measured[0]), np.zeros_like(measured[1])
        predicted = loop.transients(trajectory, period)
        if predicted is None:
            return measured
        t, at, r = predicted
        # The margins bound motion: the sample at (or after) the end, at rest, is checked on its own
        # (:meth:`_excess`). Its transient, the servo's answer to the last step of s̈ (0.28 of the
        # wrist's limit on pick-and-place), held as margin over the last 0.001 in s, slowed the
        # braking into the stop to half its s̈ and cost 1% in T. With ``at_rest`` (the stop was
        # predicted over a limit, :meth:`_over_at_rest`) it is held there as before.
        if not at_rest:
            moving = t < trajectory.duration
            at, r = at[moving], r[moving]
        up, down = _window_extremes(at, r, s, _transient_window(at, s))
        return up * (1.0 + TRANSIENT_DOUBT), down * (1.0 + TRANSIENT_DOUBT)

    def _loop(self, runs: Sequence[Run], samples: Samples | None = None) -> ClosedLoop | None:
        """The closed loop fitted to ``runs`` (None without ``transients`` or where the runs cannot tell it)."""
        if not self.transients:
            return None
        ctx = self._ctx()
        return ClosedLoop.fit(samples if samples is not None else Samples.of(runs), ctx.path, ctx.torque,
                              self._nominal(), knots=LOOP_KNOTS)

    def _missed_ahead(self, runs: Sequence[Run], s: np.ndarray, measured, period: float):
        """What the closed loop missed on the newest plan *before* it ran, each side, largest within
        :data:`MISS_WINDOW` of each point ``s``, each ``(P, dof)`` [N·m]: the loop fitted to the runs
        before that plan predicted its torques and transients, and the runs of it (its
        verifications included) measured otherwise. A fit explains the runs it was fitted to
        better than the next plan (cosine, 3 kg payload: the wrist's transient predicted 0.34 of
        its limit, measured 0.39), so each plan also keeps the last such miss. The newest plan's
        runs are the last ones with its time law (a verification, or a run the plant stopped and
        that was run again). Zero before the second plan has run, and where the runs before it
        told no closed loop."""
        zero = (np.zeros_like(measured[0]), np.zeros_like(measured[1]))
        first = len(runs) - 1
        while first > 0 and _same_law(runs[first - 1].trajectory, runs[first].trajectory):
            first -= 1
        if first < 1:
            return zero
        before = self._loop(runs[:first])
        if before is None:
            return zero
        return self._unexplained(before, runs[first:], s, measured, period)

    def _unexplained(self, loop: ClosedLoop, runs: Sequence[Run], s: np.ndarray, measured, period: float):
        """What the closed loop's prediction missed on each of ``runs``, on each side, largest
        within :data:`MISS_WINDOW` of each point ``s``, each ``(P, dof)`` [N·m]; the measured
        residuals if it diverges on one of them."""
        positions, misses, reach = [], [], []
        for run in runs:
            m = run.measurement
            predicted = loop.transients(run.trajectory, period)
            if predicted is None:
                return measured
            t, _, r = predicted
            # At the measured instants of the motion (a plant's samples may start late or have
            # gaps; what it measured at rest after the end does not bound a motion).
            moving = m.t < run.trajectory.duration
            at_t = m.t[moving]
            ref = run.trajectory.at(at_t)
            transient = _at_points(t, r, at_t)
            expected = loop.need.predict(ref.s, ref.sd, ref.sdd, spread=False)[0] + transient
            positions.append(ref.s)
            reach.append(np.abs(ref.sd) * MISS_TIME + 0.5 * np.abs(ref.sdd) * MISS_TIME ** 2)
            misses.append(m.tau[moving] - expected)
        # Every sample reaches the margin points on either side of it.
        widths = np.clip(np.concatenate(reach), (s[1] - s[0]) * (1 + 1e-9), MISS_WINDOW)
        return _window_extremes(np.concatenate(positions), np.concatenate(misses), s, MISS_WINDOW, widths)

    def _residual_margins(self, fit: TorqueMap, samples: Samples, s: np.ndarray):
        """Largest residual of every run on each side of the fit within :data:`RESIDUAL_WINDOW` of
        each point ``s``, each ``(P, dof)`` [N·m]. Every run counts, never only the newest: the
        servo's transients move with the plan (a residual scaled down with a slower plan's speed
        measured over again: 2 of 6 cases clean in 10 runs against 6 of 6, benchmark of issue 16)."""
        mean, _ = fit.predict(samples.s, samples.sd, samples.sdd, spread=False)
        return _window_extremes(samples.s, samples.tau - mean, s)

    def _check_feasible(self, fit: TorqueMap, samples: Samples, s: np.ndarray) -> None:
        """Refuse a path on which holding still alone takes more than a limit: the fit says so
        (confidently) where the slowest run so far also measured over that limit."""
        ctx = self._ctx()
        if samples.run.max() < 1:          # one run cannot tell gravity from speed
            return
        zero = np.zeros_like(s)
        mean, std = fit.predict(s, zero, zero)
        over = (np.abs(mean) - self.confidence * std) / ctx.torque
        measured = _slowest_measured(samples, s) / ctx.torque
        over = np.where(measured > 1.0, over, 0.0)
        k, j = np.unravel_index(np.argmax(over), over.shape)
        if over[k, j] > 1.0:
            raise InfeasiblePath(
                f"the path cannot be followed: holding {ctx.path.joint_names[j]} still at s = {s[k]:.3g} takes "
                f"{mean[k, j]:.4g} N·m (fitted to the runs, ±{std[k, j]:.2g}), over its limit "
                f"{ctx.torque[j]:g} N·m, at any speed")


@dataclass(frozen=True, eq=False)
class _Evidence:
    """What the runs so far tell the update: the map ``fit``, the closed ``loop`` (or None), the
    margin points ``s``, the ``misses`` and ``measured`` residual margins on each side (each
    ``(P, dof)`` [N·m]), the control ``period`` [s] and the ``windows`` a plan may be averaged over [s]."""

    fit: TorqueMap
    loop: ClosedLoop | None
    s: np.ndarray
    misses: tuple[np.ndarray, np.ndarray]
    measured: tuple[np.ndarray, np.ndarray]
    period: float
    windows: list[float]


def _common_columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The columns of two laws on [0, 1], merged; two that differ by rounding only (uniform grids
    whose sizes share a factor) are one, or their segment's s̈ would be rounding noise."""
    columns = np.union1d(a, b)
    columns = columns[np.r_[True, np.diff(columns) > 1e-12]]
    columns[-1] = 1.0
    return columns


def _upper_envelope(columns: np.ndarray, slow: np.ndarray, fast: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                       np.ndarray]:
    """``(columns, slow, top)``: ``top`` is ṡ² of the faster of two laws at each s, ``slow`` and
    ``fast`` (ṡ² on ``columns``, each linear in s between them), with a column where they cross.
    Between the columns ``top`` is one of the two laws, so on every segment it holds whatever
    rows of (s, ṡ, s̈) that law holds: the envelope of two feasible time laws is feasible."""
    d = fast - slow
    cross = np.flatnonzero(d[:-1] * d[1:] < 0)
    at = columns[cross] + (columns[cross + 1] - columns[cross]) * d[cross] / (d[cross] - d[cross + 1])
    # A crossing at a column up to rounding is that column (a segment 1e-16 long has an s̈ of
    # rounding noise, as in :func:`_common_columns`).
    gap = np.minimum(at - columns[cross], columns[cross + 1] - at)
    merged = np.union1d(columns, at[gap > 1e-12])

    def x(values):
        return np.interp(merged, columns, values)

    slow_m, fast_m = x(slow), x(fast)
    # At a crossing both laws have the same ṡ² (interpolation rounding aside).
    return merged, slow_m, np.maximum(slow_m, fast_m)


def _at_points(s: np.ndarray, table: np.ndarray, at: np.ndarray) -> np.ndarray:
    """``table`` ``(P, dof)`` on the increasing points ``s`` interpolated, column by column, at
    ``at``, ``(K, dof)``."""
    return np.column_stack([np.interp(at, s, table[:, j]) for j in range(table.shape[1])])


def _both_sdd(trajectory: Trajectory, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s̈ of ``trajectory`` at the path points ``s`` in the segment on each side of each point
    (an averaged law's s̈ is continuous: the same on both)."""
    if isinstance(trajectory, AveragedLaw):
        sdd = trajectory.states_at(s)[1]
        return sdd, sdd
    last = trajectory.s.size - 2
    right = np.clip(np.searchsorted(trajectory.s, s, side="right") - 1, 0, last)
    left = np.clip(np.searchsorted(trajectory.s, s, side="left") - 1, 0, last)
    return trajectory.segment_sdd[left], trajectory.segment_sdd[right]


def _same_law(a: Trajectory, b: Trajectory) -> bool:
    """``a`` and ``b`` are one time law (the same points and speeds, read back or not)."""
    return a.s.shape == b.s.shape and bool(np.array_equal(a.s, b.s) and np.array_equal(a.sd, b.sd))


def _transient_window(at: np.ndarray, s: np.ndarray) -> float:
    """Half-width in s over which a predicted transient sets a margin point: at least
    :data:`TRANSIENT_WINDOW`, and wide enough that every point ``s`` sees a sample ``at`` (where
    the plan is fast its samples are further apart than the margin points)."""
    gaps = np.diff(np.sort(at))
    return max(TRANSIENT_WINDOW, 0.5 * float(gaps.max(initial=0.0)) * (1 + 1e-9), 0.5 * float(s[1] - s[0]))


def _window_extremes(at: np.ndarray, values: np.ndarray, s: np.ndarray, half_width: float = RESIDUAL_WINDOW,
                     widths: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Largest positive and largest negative (as a positive number) of ``values`` (K, dof) at the
    path positions ``at`` within ``half_width`` of each point ``s``, each ``(P, dof)``; with
    ``widths`` (K,), each sample only within its own width (at most ``half_width``) of a point."""
    order = np.argsort(at, kind="stable")
    at, values = at[order], values[order]
    widths = None if widths is None else widths[order]
    lo, hi = _windows(at, s, half_width)
    up, down = np.zeros((s.size, values.shape[1])), np.zeros((s.size, values.shape[1]))
    for k in np.flatnonzero(hi > lo):
        window = values[lo[k]:hi[k]]
        if widths is not None:
            window = window[np.abs(at[lo[k]:hi[k]] - s[k]) <= widths[lo[k]:hi[k]]]
            if window.size == 0:
                continue
        up[k] = np.maximum(window.max(axis=0), 0.0)
        down[k] = np.maximum(-window.min(axis=0), 0.0)
    return up, down


def _windows(at: np.ndarray, s: np.ndarray, half_width: float = RESIDUAL_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Index bounds ``[lo, hi)`` into the sorted sample positions ``at`` of the samples within
    ``half_width`` of each point ``s``."""
    return (np.searchsorted(at, s - half_width, side="left"),
            np.searchsorted(at, s + half_width, side="right"))


def _slowest_measured(samples: Samples, s: np.ndarray) -> np.ndarray:
    """Largest measured |τ| within :data:`RESIDUAL_WINDOW` of each point ``s`` in the run that
    was slowest there, shape ``(P, dof)`` [N·m]."""
    out = np.zeros((s.size, samples.tau.shape[1]))
    slowest = np.full(s.size, np.inf)
    for r in np.unique(samples.run):
        mine = samples.run == r
        at, tau, sd = samples.s[mine], np.abs(samples.tau[mine]), samples.sd[mine]
        order = np.argsort(at)
        tau, sd = tau[order], sd[order]
        lo, hi = _windows(at[order], s)
        for k in np.flatnonzero(hi > lo):
            speed = float(sd[lo[k]:hi[k]].mean())
            if speed < slowest[k]:
                slowest[k], out[k] = speed, tau[lo[k]:hi[k]].max(axis=0)
    return out


def _solved(constraints: TorqueMapConstraints, path, window: float, jerk, tightenings: int = TIGHTENINGS) -> Trajectory:
    """The time law to run on ``constraints``: the continuous solve averaged over ``window`` [s]
    or, with ``jerk`` limits [rad/s³], over the shortest window that keeps them (and the rows,
    :func:`~topto.core.jerk.jerk_limited`), so that the margins are placed at the states the
    plant will run."""
    return time_optimal(constraints, path, smooth=0.0 if jerk is not None else window, tightenings=tightenings,
                        jerk=jerk, boundary=constraints.boundary)


def _within_jerk(law: Trajectory, jerk, kinematic: KinematicConstraints) -> bool:
    """``law`` keeps the jerk limits (less their margin) and the kinematic rows where its plan did."""
    plan = _plan_of(law)
    return (jerk_ratio(law, np.asarray(jerk) * (1.0 - JERK_MARGIN)) <= 1.0
            and float(row_ratios(kinematic, law.sample(ROW_PERIOD), plan).max(initial=0.0)) <= 1.0)


def _plan_of(law: Trajectory) -> Trajectory:
    """The plan an averaged law averages, or ``law`` itself."""
    return law.plan if isinstance(law, AveragedLaw) and law.plan is not None else law

