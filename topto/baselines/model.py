"""Torque constraints from a dynamic model, and the model-based planners (NI-like, toppra, COPP,
dp on torque rows, the oracles).

Along a path, ``τ = M(q) q̈ + C(q, q̇) q̇ + g(q)`` with ``q̇ = q′ṡ`` and
``q̈ = q′s̈ + q″ṡ²`` is linear in ``(s̈, ṡ²)``:
``τ = a(s) s̈ + b(s) ṡ² + g(q)`` with ``a = M q′`` (rotor inertia included) and
``b = M q″ + C(q, q′) q′``, both from RNEA: ``a = RNEA(q, 0, q′) − g``,
``b = RNEA(q, q′, q″) − g``. Coulomb friction adds ``F_c sign(q′)`` to the constant
(ṡ > 0 along the path). Each joint's torque limit is then one more row
``−τ_max − c ≤ a s̈ + b ṡ² ≤ τ_max − c`` of the same kind as the kinematic rows, so the
grid, the action table (checked inside every segment) and dp work unchanged.
Viscous friction ``B q′ ṡ`` is not linear in ṡ²: it is bounded by lines in ṡ² that
hold for every ṡ² in [0, X] — the tangent of the concave side at a reference ṡ₀², the chord
of the convex side — so the rows stay conservative, and tight at ṡ₀ (the oracle iterates
ṡ₀ on its own solution). A torque sensor's bias shifts the limits it is judged against.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from topto.core.constraints import LIMIT_MARGIN, KinematicConstraints, LinearRows, sdd_bounds, validate_limits
from topto.core.errors import ConfigError, LearningError
from topto.core.jerk import JERK_MARGIN
from topto.robots.robot import inverse_dynamics, path_torque_terms

__all__ = ["TorqueConstraints", "BaselineResult", "run_baseline", "BASELINES", "ORACLES"]

#: The model-based planners.
BASELINES = ("ni", "toppra", "copp", "copp-jerk", "dp-torque", "oracle", "oracle-verified", "oracle-grid")
#: The baselines planned on the plant's own dynamics (``SimulatedPlant.true_dynamics()``).
ORACLES = ("oracle", "oracle-verified", "oracle-grid")
#: Points of the numerical integration along s.
NI_POINTS = 2000


class TorqueConstraints(KinematicConstraints):
    """Joint velocity, acceleration and torque limits along a path, torques from ``model``.

    Args:
        path: The path q(s).
        velocity, acceleration: Joint limits [rad/s], [rad/s²].
        model: A Pinocchio model (its ``armature`` is the rotor inertia).
        torque: Joint torque limits ``|τ_i| ≤ τ_i`` [N·m].
        coulomb: Coulomb friction per joint [N·m] (default none).
    """

    name = "torque"

    def __init__(self, path, velocity, acceleration, *, model, torque, coulomb=None, viscous=None,
                 bias=None, sd_ref=None, sd_top=None):
        super().__init__(path, velocity, acceleration)
        self.model, self.data = model, model.createData()
        self.torque = validate_limits(torque, path.dof, "torque", "N·m")
        zero = np.zeros(path.dof)
        self.coulomb = zero if coulomb is None else np.asarray(coulomb, dtype=float)
        self.viscous = zero if viscous is None else np.asarray(viscous, dtype=float)
        self.bias = zero if bias is None else np.asarray(bias, dtype=float)
        # Viscous bounds: ṡ₀(s) where the tangent touches (a callable), X = sd_top² the top of ṡ².
        self.sd_ref, self.sd_top = sd_ref, sd_top
        if np.any(self.viscous) and (sd_ref is None or sd_top is None):
            raise ValueError("viscous friction needs sd_ref and sd_top")

    def torque_terms(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b, c)`` at ``s``, each ``(K, dof)``: τ = a s̈ + b ṡ² + c [N·m]."""
        q, dq, ddq = self.path.derivatives(np.asarray(s, dtype=float))
        a, b, g = path_torque_terms(self.model, self.data, q, dq, ddq)
        return a, b, g + self.coulomb * np.sign(dq)

    def rows(self, s) -> LinearRows:
        kinematic = super().rows(s)
        s = np.atleast_1d(np.asarray(s, dtype=float))
        a, b, c = self.torque_terms(s)
        limit = self.torque * (1.0 - LIMIT_MARGIN)
        c = c + self.bias                       # what the sensor reads is judged, bias included
        if np.any(np.abs(c) > limit):
            k, j = np.unravel_index(np.argmax(np.abs(c) / limit), c.shape)
            raise ConfigError(f"joint {self.path.joint_names[j]} needs {c[k, j]:.4g} N·m to hold the path still at "
                              f"s = {s[k]:.4g}, over its torque limit {self.torque[j]:g} N·m")
        b_up = b_lo = b
        c_up = c_lo = c
        if np.any(self.viscous):
            v = self.viscous * self.path.dq(s)                       # τ_visc = v ṡ
            x0 = np.maximum(np.asarray(self.sd_ref(s), dtype=float) ** 2, 1e-6)[:, None]
            top = float(self.sd_top) ** 2
            # Upper row needs an upper bound of v√x, the lower row a lower bound.
            tangent_slope, tangent_const = v / (2 * np.sqrt(x0)), v * np.sqrt(x0) / 2
            chord_slope = v / np.sqrt(top)
            b_up = b + np.where(v > 0, tangent_slope, chord_slope)
            c_up = c + np.where(v > 0, tangent_const, 0.0)
            b_lo = b + np.where(v < 0, tangent_slope, chord_slope)
            c_lo = c + np.where(v < 0, tangent_const, 0.0)
            if np.any(limit - c_up < 0) or np.any(-limit - c_lo > 0):
                raise ConfigError("the friction bounds leave no torque to move the path")
        # lower ≤ a s̈ + b ṡ² holds for both bounds: two rows per joint when they differ.
        return LinearRows(a=np.hstack([kinematic.a, a, a]), b=np.hstack([kinematic.b, b_up, b_lo]),
                          lower=np.hstack([kinematic.lower, np.full_like(a, -np.inf), -limit - c_lo]),
                          upper=np.hstack([kinematic.upper, limit - c_up, np.full_like(a, np.inf)]))


@dataclass
class BaselineResult:
    """A model-based plan.

    Attributes:
        name: The baseline (one of :data:`BASELINES`).
        trajectory: Its time law (constant s̈ between grid columns).
        plan_s: Planning wall time [s].
        model_peak_ratio: Peak |τ_model| / τ_max per joint along the trajectory, sampled at
            :data:`CHECK_PERIOD` (0.1 ms) [-].
        shrink: Factor the limits were multiplied by so that the 0.1 ms check passes (toppra, copp, ni).
    """

    name: str
    trajectory: object
    plan_s: float
    model_peak_ratio: np.ndarray
    shrink: float = 1.0


#: Period at which a baseline's time law is checked against its model [s]: ten samples per
#: millisecond, so that no peak between a plant's 1 ms samples goes unseen.
CHECK_PERIOD = 1e-4


def model_peaks(trajectory, model, torque, coulomb=None, period: float = CHECK_PERIOD, viscous=None,
                bias=None) -> np.ndarray:
    """Peak |τ| / τ_max per joint of ``model`` (with friction and a sensor bias, if given)
    along ``trajectory`` sampled at ``period``."""
    return _torque_peaks(_sampled(trajectory, period), model, torque, coulomb, viscous, bias)


def _sampled(trajectory, period: float):
    """``trajectory`` sampled every ``period``, unless it would not fit in memory (a plan that stalls)."""
    if trajectory.duration / period > 5e7:
        raise LearningError(f"the plan lasts {trajectory.duration:.3g} s: it does not move")
    return trajectory.sample(period)


def _torque_peaks(ref, model, torque, coulomb=None, viscous=None, bias=None) -> np.ndarray:
    """Peak |τ| / τ_max per joint of ``model`` along the sampled trajectory ``ref``."""
    tau = inverse_dynamics(model, model.createData(), ref.q, ref.qd, ref.qdd)
    if coulomb is not None:
        tau = tau + np.asarray(coulomb) * np.sign(ref.qd)
    if viscous is not None:
        tau = tau + np.asarray(viscous) * ref.qd
    if bias is not None:
        tau = tau + np.asarray(bias)
    return np.max(np.abs(tau), axis=0) / np.asarray(torque, dtype=float)


def _overshoot(trajectory, model, limits, coulomb) -> tuple[np.ndarray, float]:
    """Model torque peaks per joint, and the worst ratio to any limit (torque, joint velocity
    or acceleration) along ``trajectory``, sampled once every :data:`CHECK_PERIOD`."""
    sample = _sampled(trajectory, CHECK_PERIOD)
    peaks = _torque_peaks(sample, model, limits["torque"], coulomb)
    kinematic = max(float(np.max(np.abs(sample.qd) / limits["velocity"])),
                    float(np.max(np.abs(sample.qdd) / limits["acceleration"])))
    return peaks, max(float(peaks.max()), kinematic)


def run_baseline(name: str, path, limits: dict, model, grid: tuple[int, int], *, coulomb=None,
                 dynamics: dict | None = None) -> BaselineResult:
    """Plan ``path`` with baseline ``name`` under ``limits`` and the dynamic ``model``.

    The oracles need ``dynamics``: the plant's own (``SimulatedPlant.true_dynamics()``).
    ``oracle-verified`` plans as ``oracle``; its time scaling on the plant is
    :func:`topto.app.baseline_runs.run_on_plant`'s.
    """
    if name == "dp-torque":
        return _dp_torque(path, limits, model, grid, coulomb)
    if name == "ni":
        return _ni(path, limits, model, coulomb)
    if name in ORACLES:
        if dynamics is None:
            raise ConfigError("the oracle needs the plant's own dynamics, which this plant does not give "
                              "(a real robot)")
        if name == "oracle-grid":
            return _oracle_grid(path, limits, dynamics, grid)
        return _oracle(path, limits, dynamics, name)
    if name == "toppra":
        return _toppra(path, limits, model, grid[0], coulomb)
    if name == "copp":
        return _copp(path, limits, model, grid[0], coulomb)
    if name == "copp-jerk":
        if limits.get("jerk") is None:
            raise ConfigError("the copp-jerk baseline plans within jerk limits: give --jerk-limit")
        return _copp(path, limits, model, grid[0], coulomb, jerk=np.asarray(limits["jerk"], dtype=float))
    raise ConfigError(f"unknown baseline '{name}' (known: {', '.join(BASELINES)})")


def _dp_torque(path, limits, model, grid, coulomb) -> BaselineResult:
    from topto.core.problem import build_problem
    from topto.learners.dp import DPLearner

    t0 = time.perf_counter()
    constraints = TorqueConstraints(path, limits["velocity"], limits["acceleration"], model=model,
                                    torque=limits["torque"], coulomb=coulomb)
    problem = build_problem(constraints, *grid)
    trajectory = DPLearner().learn(problem).trajectory(problem, path)
    elapsed = time.perf_counter() - t0
    return BaselineResult("dp-torque", trajectory, elapsed, model_peaks(trajectory, model, limits["torque"], coulomb))


def _true_constraints(path, limits, dynamics, sd_ref, sd_top) -> TorqueConstraints:
    """The torque rows of the plant's own dynamics, viscous friction bounded at ``sd_ref(s)``."""
    return TorqueConstraints(path, limits["velocity"], limits["acceleration"], model=dynamics["model"],
                             torque=limits["torque"], coulomb=dynamics["coulomb"], viscous=dynamics["viscous"],
                             bias=dynamics["bias"], sd_ref=sd_ref, sd_top=sd_top)


def _oracle(path, limits, dynamics, name: str = "oracle", iterations: int = 3) -> BaselineResult:
    """The continuous time-optimal plan (:func:`~topto.core.topp.time_optimal`) on the plant's
    true dynamics: its perturbed model, Coulomb and viscous friction and sensor bias. The
    viscous tangent is re-centred on the previous solution's ṡ; the chord runs to the
    kinematic optimum's top ṡ (no solution with more rows goes faster anywhere)."""
    from topto.core.topp import time_optimal

    t0 = time.perf_counter()
    previous = time_optimal(KinematicConstraints(path, limits["velocity"], limits["acceleration"]), path)
    top = float(previous.sd.max()) * (1 + 1e-6)
    trajectory = previous
    for _ in range(iterations if np.any(dynamics["viscous"]) else 1):
        ref = previous
        trajectory = time_optimal(_true_constraints(path, limits, dynamics,
                                                    lambda s, ref=ref: np.interp(s, ref.s, ref.sd), top), path)
        previous = trajectory
    elapsed = time.perf_counter() - t0
    peaks = model_peaks(trajectory, dynamics["model"], limits["torque"], dynamics["coulomb"],
                        viscous=dynamics["viscous"], bias=dynamics["bias"])
    return BaselineResult(name, trajectory, elapsed, peaks)


def _oracle_grid(path, limits, dynamics, grid, iterations: int = 3) -> BaselineResult:
    """dp with the plant's true dynamics: its perturbed model, Coulomb and viscous friction and
    sensor bias; the viscous bound is re-centred on the previous solution's ṡ each iteration."""
    from topto.core.problem import build_problem
    from topto.learners.dp import DPLearner

    t0 = time.perf_counter()
    kinematic = KinematicConstraints(path, limits["velocity"], limits["acceleration"])
    start = build_problem(kinematic, *grid)
    top = float(start.grid.sd[-1])                  # the top of every ṡ axis built below (the MVC only shrinks)
    reference = DPLearner().learn(start)
    columns = np.linspace(0.0, 1.0, grid[0])
    sd = start.grid.sd[reference.path]
    trajectory = None
    for _ in range(iterations if np.any(dynamics["viscous"]) else 1):
        ref = sd.copy()
        constraints = _true_constraints(path, limits, dynamics, lambda s, ref=ref: np.interp(s, columns, ref), top)
        problem = build_problem(constraints, *grid)
        solution = DPLearner().learn(problem)
        trajectory = solution.trajectory(problem, path)
        sd = problem.grid.sd[solution.path]
    elapsed = time.perf_counter() - t0
    peaks = model_peaks(trajectory, dynamics["model"], limits["torque"], dynamics["coulomb"],
                        viscous=dynamics["viscous"], bias=dynamics["bias"])
    return BaselineResult("oracle-grid", trajectory, elapsed, peaks)


def _bounds(rows, k: int, x: float) -> tuple[float, float]:
    """s̈ bounds of the state (s_k, ṡ² = x) from the rows at s_k (lo > hi: infeasible)."""
    lo, hi = sdd_bounds(rows.a[k], rows.b[k], rows.lower[k], rows.upper[k], x)
    return float(lo), float(hi)


def _ni(path, limits, model, coulomb, points: int = NI_POINTS) -> BaselineResult:
    """The numerical-integration method (NI-like): bang-bang integration in the phase plane.

    On ``points`` values of s, in x = ṡ²: a backward pass integrates the largest deceleration
    from (1, 0), capped by the maximum-velocity curve — the highest x from which the end is
    still reachable; a forward pass integrates the largest acceleration from (0, 0), capped
    by the backward curve. The switch between them is where the forward curve meets the
    backward one. The result is joined by constant s̈ (dx/ds = 2 s̈ per step), checked every
    0.1 ms against the model, and integrated again with shrunk limits while it overshoots.
    """
    from topto.core.trajectory import Trajectory

    t0 = time.perf_counter()
    s_pts = np.linspace(0.0, 1.0, points)
    ds = s_pts[1] - s_pts[0]
    shrink = 1.0 - LIMIT_MARGIN
    for _ in range(8):
        scaled = {k: np.asarray(limits[k], float) * shrink for k in ("velocity", "acceleration", "torque")}
        constraints = TorqueConstraints(path, scaled["velocity"], scaled["acceleration"], model=model,
                                        torque=scaled["torque"], coulomb=coulomb)
        rows = constraints.rows(s_pts)
        mvc = np.minimum(constraints.mvc(s_pts) ** 2, 1e12)
        back = np.empty(points)
        back[-1] = 0.0
        for k in range(points - 1, 0, -1):
            lo, hi = _bounds(rows, k, back[k])
            decel = lo if np.isfinite(lo) and lo <= hi else 0.0
            back[k - 1] = min(mvc[k - 1], max(back[k] - 2 * ds * decel, 0.0))
        x = np.empty(points)
        x[0] = 0.0
        for k in range(points - 1):
            lo, hi = _bounds(rows, k, x[k])
            accel = hi if np.isfinite(hi) and lo <= hi else 0.0
            x[k + 1] = min(back[k + 1], max(x[k] + 2 * ds * accel, 0.0))
        if np.any(x[1:-1] <= 0.0):
            raise LearningError(f"ni: the integration stops at s = {s_pts[int(np.argmax(x[1:-1] <= 0)) + 1]:.4g} "
                                f"(the limits leave no acceleration there)")
        sd = np.sqrt(x)
        sd[-1] = 0.0
        trajectory = Trajectory(path, s_pts, sd)
        peaks, worst = _overshoot(trajectory, model, limits, coulomb)
        if worst <= 1.0:
            break
        shrink /= worst * (1 + 1e-4)
    else:
        raise LearningError(f"ni: the trajectory still exceeds the limits by {worst - 1:.2%} after 8 integrations")
    return BaselineResult("ni", trajectory, time.perf_counter() - t0, peaks, shrink)


class _ToppraPath:
    """topto's path as toppra's geometric path (s ∈ [0, 1])."""

    def __init__(self, path):
        self.path = path
        self.dof = path.dof
        self.path_interval = np.array([0.0, 1.0])

    def __call__(self, positions, order=0):
        s = np.atleast_1d(np.asarray(positions, dtype=float))
        value = self.path.derivatives(np.clip(s, 0.0, 1.0))[order]
        return value[0] if np.ndim(positions) == 0 else value

    def eval(self, positions):
        return self(positions, 0)

    def evald(self, positions):
        return self(positions, 1)

    def evaldd(self, positions):
        return self(positions, 2)


def _toppra(path, limits, model, n: int, coulomb) -> BaselineResult:
    """TOPP-RA on the same columns as the grid (see :func:`_replanned`)."""
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
    except ImportError:
        raise ConfigError("the toppra baseline needs the toppra package: pip install toppra") from None

    toppra.setup_logging("WARNING")
    data = model.createData()
    friction = np.zeros(path.dof) if coulomb is None else np.asarray(coulomb, dtype=float)

    def inverse(q, qd, qdd):
        return inverse_dynamics(model, data, q, qd, qdd)[0]

    geometric = _ToppraPath(path)

    def solve(columns, vel, acc, tau):
        # Interpolation: each segment's constraints hold at both its ends (collocation, toppra's
        # default for torque, checks one end only and overshoots 1–2% between columns here).
        scheme = toppra.constraint.DiscretizationType.Interpolation
        constraints = [toppra.constraint.JointVelocityConstraint(np.column_stack([-vel, vel])),
                       toppra.constraint.JointAccelerationConstraint(np.column_stack([-acc, acc])),
                       toppra.constraint.JointTorqueConstraint(inverse, np.column_stack([-tau, tau]), friction,
                                                                discretization_scheme=scheme)]
        for constraint in constraints:
            constraint.set_discretization_type(scheme)
        instance = toppra.algorithm.TOPPRA(constraints, geometric, gridpoints=columns)
        return np.asarray(instance.compute_parameterization(0.0, 0.0)[1], dtype=float)     # ṡ at the columns

    return _replanned("toppra", solve, path, limits, model, n, coulomb)


def _copp(path, limits, model, n: int, coulomb, jerk=None) -> BaselineResult:
    """COPP's second-order reachability solver (``copp_py.solver.topp2_ra``) on the same columns
    as the grid, torques from the model's RNEA (see :func:`_replanned`); with ``jerk`` limits
    [rad/s³] (``copp-jerk``), its third-order solver ``topp3_socp`` linearised at that solve's ṡ²,
    q‴ from finite differences of the path's q″ (the path gives two derivatives)."""
    try:
        import copp_py as copp
    except ImportError:
        raise ConfigError("the copp baseline needs COPP's Python binding: pip install copp-py") from None

    data = model.createData()
    friction = np.zeros(path.dof) if coulomb is None else np.asarray(coulomb, dtype=float)

    def inverse(q, qd, qdd):
        # ṡ > 0 along the path: Coulomb friction has the sign of q′, as in the torque rows.
        return inverse_dynamics(model, data, q, qd, qdd)[0] + friction * np.sign(qd)

    def solve(columns, vel, acc, tau):
        q, dq, ddq = path.derivatives(columns)[:3]
        arm = copp.Robot(path.dof, inverse_dynamics=inverse)
        arm.append_s(columns)
        arm.set_q(q, dq, ddq, 0, **({} if jerk is None else {"dddq": _third_derivative(path, columns)}))
        arm.add_velocity_limits(vel, -vel, start_idx_s=0, length=columns.size)
        arm.add_acceleration_limits(acc, -acc, start_idx_s=0, length=columns.size)
        arm.add_torque_limits(tau, -tau, start_idx_s=0, length=columns.size)
        problem = copp.solver.topp2_ra.Problem(arm.constraints, idx_s_interval=(0, columns.size - 1),
                                               a_boundary=(0.0, 0.0))
        try:
            sd2 = np.asarray(copp.solver.topp2_ra.solve(problem), dtype=float)      # ṡ² at the columns
            if jerk is not None:
                # The same jerk margin as topto's own laws keep (the limit is checked every 0.1 ms).
                cap = jerk * (1.0 - JERK_MARGIN)
                arm.add_jerk_limits(cap, -cap, start_idx_s=0, length=columns.size)
                third = copp.solver.topp3_socp.Problem(arm.constraints, np.maximum(sd2, 1e-9), idx_s_start=0,
                                                       num_stationary_max=1)
                sd2 = np.asarray(copp.solver.topp3_socp.solve(third).a, dtype=float)
        except copp.CoppError as exc:
            raise LearningError(f"copp found no parametrisation of the path under these limits ({exc})") from None
        return np.sqrt(np.maximum(sd2, 0.0))

    return _replanned("copp" if jerk is None else "copp-jerk", solve, path, limits, model, n, coulomb)


def _third_derivative(path, s: np.ndarray, step: float = 1e-5) -> np.ndarray:
    """q‴ = d³q/ds³ at ``s`` by central differences of q″ (one-sided at the ends) [rad]."""
    up, down = np.minimum(s + step, 1.0), np.maximum(s - step, 0.0)
    return (path.ddq(up) - path.ddq(down)) / (up - down)[:, None]


def _replanned(name: str, solve, path, limits, model, n: int, coulomb) -> BaselineResult:
    """A solver's ṡ at ``n`` columns (``solve(columns, vel, acc, tau)``) joined by constant s̈
    (topto's time law), checked every 0.1 ms against the model and the kinematic limits and,
    while it overshoots between columns, planned again with the limits shrunk by the excess."""
    from topto.core.trajectory import Trajectory

    columns = np.linspace(0.0, 1.0, n)
    t0 = time.perf_counter()
    shrink = 1.0 - LIMIT_MARGIN
    for _ in range(8):
        vel, acc, tau = (np.asarray(limits[k], float) * shrink for k in ("velocity", "acceleration", "torque"))
        sd = solve(columns, vel, acc, tau)
        if sd.shape != columns.shape or not np.all(np.isfinite(sd)):
            raise LearningError(f"{name} found no parametrisation of the path under these limits")
        sd[0] = sd[-1] = 0.0
        sd[1:-1] = np.maximum(sd[1:-1], 1e-9)
        trajectory = Trajectory(path, columns, sd)
        peaks, worst = _overshoot(trajectory, model, limits, coulomb)
        if worst <= 1.0:
            break
        shrink /= worst * (1 + 1e-4)          # overshoot between columns: plan again, tighter
    else:
        raise LearningError(f"{name}'s trajectory still exceeds the limits by {worst - 1:.2%} between its grid "
                            f"points after 8 re-plans")
    elapsed = time.perf_counter() - t0
    return BaselineResult(name, trajectory, elapsed, peaks, shrink)
