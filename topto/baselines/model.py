"""Torque constraints from a dynamic model, and the two model-based planners that use them.

Along a path, ``τ = M(q) q̈ + C(q, q̇) q̇ + g(q)`` with ``q̇ = q′ṡ`` and
``q̈ = q′s̈ + q″ṡ²`` is linear in ``(s̈, ṡ²)``:
``τ = a(s) s̈ + b(s) ṡ² + g(q)`` with ``a = M q′`` (rotor inertia included) and
``b = M q″ + C(q, q′) q′``, both from RNEA: ``a = RNEA(q, 0, q′) − g``,
``b = RNEA(q, q′, q″) − g``. Coulomb friction adds ``F_c sign(q′)`` to the constant
(ṡ > 0 along the path). Each joint's torque limit is then one more row
``−τ_max − c ≤ a s̈ + b ṡ² ≤ τ_max − c`` of the same kind as the kinematic rows, so the
grid, the action table (checked inside every segment) and dp work unchanged.
Viscous friction (``B q′ ṡ``, not linear in ṡ²) is not modelled here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..constraints import LIMIT_MARGIN, KinematicConstraints, LinearRows, validate_limits
from ..errors import ConfigError, LearningError
from ..robot import inverse_dynamics

__all__ = ["TorqueConstraints", "BaselineResult", "run_baseline", "BASELINES"]

#: The model-based planners.
BASELINES = ("toppra", "dp-torque")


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

    def __init__(self, path, velocity, acceleration, *, model, torque, coulomb=None):
        super().__init__(path, velocity, acceleration)
        self.model, self.data = model, model.createData()
        self.torque = validate_limits(torque, path.dof, "torque", "N·m")
        self.coulomb = np.zeros(path.dof) if coulomb is None else np.asarray(coulomb, dtype=float)

    def torque_terms(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, b, c)`` at ``s``, each ``(K, dof)``: τ = a s̈ + b ṡ² + c [N·m]."""
        q, dq, ddq = self.path.derivatives(np.asarray(s, dtype=float))
        zero = np.zeros_like(q)
        g = inverse_dynamics(self.model, self.data, q, zero, zero)
        a = inverse_dynamics(self.model, self.data, q, zero, dq) - g
        b = inverse_dynamics(self.model, self.data, q, dq, ddq) - g
        return a, b, g + self.coulomb * np.sign(dq)

    def rows(self, s) -> LinearRows:
        kinematic = super().rows(s)
        a, b, c = self.torque_terms(s)
        limit = self.torque * (1.0 - LIMIT_MARGIN)
        if np.any(np.abs(c) > limit):
            k, j = np.unravel_index(np.argmax(np.abs(c) / limit), c.shape)
            raise ConfigError(f"joint {self.path.joint_names[j]} needs {c[k, j]:.4g} N·m to hold the path still at "
                              f"s = {np.atleast_1d(s)[k]:.4g}, over its torque limit {self.torque[j]:g} N·m")
        return LinearRows(a=np.hstack([kinematic.a, a]), b=np.hstack([kinematic.b, b]),
                          lower=np.hstack([kinematic.lower, -limit - c]),
                          upper=np.hstack([kinematic.upper, limit - c]))


@dataclass
class BaselineResult:
    """A model-based plan.

    Attributes:
        name: ``toppra`` or ``dp-torque``.
        trajectory: Its time law (constant s̈ between grid columns).
        plan_s: Planning wall time [s].
        model_peak_ratio: Peak |τ_model| / τ_max per joint along the trajectory, sampled at
            :data:`CHECK_PERIOD` (0.1 ms) [-].
        shrink: Factor the limits were multiplied by so that the 0.1 ms check passes (toppra).
    """

    name: str
    trajectory: object
    plan_s: float
    model_peak_ratio: np.ndarray
    shrink: float = 1.0


#: Period at which a baseline's time law is checked against its model [s]: ten samples per
#: millisecond, so that no peak between a plant's 1 ms samples goes unseen.
CHECK_PERIOD = 1e-4


def model_peaks(trajectory, model, torque, coulomb=None, period: float = CHECK_PERIOD) -> np.ndarray:
    """Peak |τ| / τ_max per joint of ``model`` along ``trajectory`` sampled at ``period``."""
    ref = trajectory.sample(period)
    tau = inverse_dynamics(model, model.createData(), ref.q, ref.qd, ref.qdd)
    if coulomb is not None:
        tau = tau + np.asarray(coulomb) * np.sign(ref.qd)
    return np.max(np.abs(tau), axis=0) / np.asarray(torque, dtype=float)


def run_baseline(name: str, path, limits: dict, model, grid: tuple[int, int], *, coulomb=None) -> BaselineResult:
    """Plan ``path`` with baseline ``name`` under ``limits`` and the dynamic ``model``."""
    if name == "dp-torque":
        return _dp_torque(path, limits, model, grid, coulomb)
    if name == "toppra":
        return _toppra(path, limits, model, grid[0], coulomb)
    raise ConfigError(f"unknown baseline '{name}' (known: {', '.join(BASELINES)})")


def _dp_torque(path, limits, model, grid, coulomb) -> BaselineResult:
    from ..learners.dp import DPLearner
    from ..problem import build_problem

    t0 = time.perf_counter()
    constraints = TorqueConstraints(path, limits["velocity"], limits["acceleration"], model=model,
                                    torque=limits["torque"], coulomb=coulomb)
    problem = build_problem(constraints, *grid)
    trajectory = DPLearner().learn(problem).trajectory(problem, path)
    elapsed = time.perf_counter() - t0
    return BaselineResult("dp-torque", trajectory, elapsed, model_peaks(trajectory, model, limits["torque"], coulomb))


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
    """TOPP-RA on the same columns as the grid, its ṡ at the columns joined by constant s̈
    (topto's time law), checked every 0.1 ms against the model and the kinematic limits and,
    while it overshoots between columns, re-planned with the limits shrunk by the excess."""
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
    except ImportError:
        raise ConfigError("the toppra baseline needs the toppra package: pip install toppra") from None
    from ..trajectory import Trajectory

    toppra.setup_logging("WARNING")
    data = model.createData()
    friction = np.zeros(path.dof) if coulomb is None else np.asarray(coulomb, dtype=float)

    def inverse(q, qd, qdd):
        return inverse_dynamics(model, data, q, qd, qdd)[0]

    geometric = _ToppraPath(path)
    columns = np.linspace(0.0, 1.0, n)
    t0 = time.perf_counter()
    shrink = 1.0 - LIMIT_MARGIN
    for _ in range(8):
        vel, acc, tau = (np.asarray(limits[k], float) * shrink for k in ("velocity", "acceleration", "torque"))
        constraints = [toppra.constraint.JointVelocityConstraint(np.column_stack([-vel, vel])),
                       toppra.constraint.JointAccelerationConstraint(np.column_stack([-acc, acc])),
                       toppra.constraint.JointTorqueConstraint(inverse, np.column_stack([-tau, tau]), friction)]
        instance = toppra.algorithm.TOPPRA(constraints, geometric, gridpoints=columns)
        sd = np.asarray(instance.compute_parameterization(0.0, 0.0)[1], dtype=float)     # ṡ at the columns
        if sd.shape != columns.shape or not np.all(np.isfinite(sd)):
            raise LearningError("toppra found no parametrisation of the path under these limits")
        sd[0] = sd[-1] = 0.0
        sd[1:-1] = np.maximum(sd[1:-1], 1e-9)
        trajectory = Trajectory(path, columns, sd)
        peaks = model_peaks(trajectory, model, limits["torque"], coulomb)
        sample = trajectory.sample(CHECK_PERIOD)
        kin = max(float(np.max(np.abs(sample.qd) / limits["velocity"])),
                  float(np.max(np.abs(sample.qdd) / limits["acceleration"])))
        worst = max(float(peaks.max()), kin)
        if worst <= 1.0:
            break
        shrink /= worst * (1 + 1e-4)          # overshoot between columns: plan again, tighter
    else:
        raise LearningError(f"toppra's trajectory still exceeds the limits by {worst - 1:.2%} between its grid "
                            f"points after 8 re-plans")
    elapsed = time.perf_counter() - t0
    return BaselineResult("toppra", trajectory, elapsed, peaks, shrink)
