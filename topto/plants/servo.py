"""What the simulated servo plants (MuJoCo, PyBullet) share: the servo law and its run.

A simulator plugin supplies four things — the plant's exact inverse dynamics
(``_inverse``), and a physics state it can reset, read and step under a motor
torque (``_reset``, ``_state``, ``_step``) — and :class:`ServoPlant` does the rest:

``closed-loop`` tracking runs a servo at the physics rate (``substeps`` per control
period, as a drive's inner loop runs faster than its setpoints) on the exact
reference: ``τ = τ_ff + K_p (q_ref − q) + K_d (q̇_ref − q̇)``, with ``τ_ff`` the
*nominal* model's inverse dynamics along the reference. The gains put each joint at
``bandwidth_hz`` with ``damping_ratio`` on the nominal inertia the joint sees at the
start of the path: ``K_p = I ω²``, ``K_d = 2 ζ I ω``. The servo first holds the start
pose for ``settle_s`` with gravity-only feedforward, so the run starts from rest
under the plant's own gravity. Positions and torque commands are sampled at each
control instant; the measured torque is the command read through the mismatch
profile's biased, noisy sensor.

``ideal`` tracking returns the plant's exact inverse dynamics along the reference.
"""

from __future__ import annotations

import abc

import numpy as np

from topto.core.checks import check_number
from topto.core.errors import ConfigError, DriveFault, PlantError
from topto.core.measurement import Measurement
from topto.core.trajectory import Trajectory
from topto.plants.base import SimulatedPlant, check_period_and_seed, realise_mismatch
from topto.robots.robot import inverse_dynamics

__all__ = ["ServoPlant", "TRACKING_MODES", "DIVERGED"]

TRACKING_MODES = ("closed-loop", "ideal")
#: Tracking error above which a closed-loop run is stopped as diverged [rad].
DIVERGED = 0.5


class _OneSample:
    """A reference of one or a few samples, for :meth:`ServoPlant._inverse`."""

    def __init__(self, q, qd, qdd):
        self.q, self.qd, self.qdd = q, qd, qdd
        self.t = np.zeros(q.shape[0])


class ServoPlant(SimulatedPlant):
    """A simulated arm with a mismatch profile, tracked by a servo or by exact inverse dynamics.

    Args:
        robot: A loaded :class:`~topto.robots.robot.Robot` (its URDF is simulated).
        control_period: Servo and measurement period [s] (1 ms in the paper).
        seed: Seed of the torque-sensor noise (one stream per execution).
        mismatch: Mismatch profile (name, TOML file or object); ``none``: the nominal model.
        torque_limit, velocity_limit: Per-joint limits that relative profiles refer to.
        tracking: ``closed-loop`` (servo with feedback) or ``ideal`` (exact inverse dynamics).
        substeps: Physics steps per control period (timestep = period / substeps).
        bandwidth_hz: Position-loop bandwidth of the servo [Hz].
        damping_ratio: Damping ratio of the servo [-].
        settle_s: Time the servo holds the start pose before the trajectory starts [s]
            (not measured).
        torque_ceiling: The drives' hard torque ceiling, × the torque limit (3; null: none):
            a run whose torque passes it is cut off there, its samples kept (DriveFault).
        on_trip: ``stop`` ends the loop at a cut-off; ``mark`` marks the states reached and goes on.
    """

    @classmethod
    def from_context(cls, context, **options):
        """The drives' hard torque ceiling and the trip policy are the plan's (``--torque-trip``, ``--on-trip``)."""
        return super().from_context(context, torque_ceiling=context.torque_trip, on_trip=context.on_trip, **options)

    def _configure(self, robot, control_period, seed, mismatch, torque_limit, velocity_limit,
                   tracking, substeps, bandwidth_hz, damping_ratio, settle_s, torque_ceiling=3.0,
                   on_trip="stop") -> None:
        """Validate and store the common options (subclasses call this first)."""
        self.control_period, self.seed = check_period_and_seed(self.name, control_period, seed)
        if tracking not in TRACKING_MODES:
            raise ConfigError(f"{self.name} plant: tracking must be one of {', '.join(TRACKING_MODES)}, "
                              f"got {tracking!r}")
        where = f"{self.name} plant: "
        check_number(substeps, "substeps", 1, 1000, integer=True, where=where)
        for key, value, top in (("bandwidth_hz", bandwidth_hz, 1e4), ("damping_ratio", damping_ratio, 10.0),
                                ("settle_s", settle_s, 10.0)):
            check_number(value, key, 0, top, lo_open=key != "settle_s", where=where)
        if bandwidth_hz > 0.2 / self.control_period:
            # Named for both knobs: the bandwidth is often the default the user never set.
            raise ConfigError(f"{where}a control period of {self.control_period:g} s is too long for a "
                              f"{bandwidth_hz:g} Hz servo (bandwidth_hz): at most {0.2 / bandwidth_hz:g} s, "
                              f"or lower bandwidth_hz to at most {0.2 / self.control_period:g}")
        self.robot = robot
        self.tracking, self.substeps = tracking, substeps
        self.bandwidth_hz, self.damping_ratio = float(bandwidth_hz), float(damping_ratio)
        self.settle_s = float(settle_s)
        self.perturbation = realise_mismatch(mismatch, robot, torque_limit, velocity_limit)
        if torque_ceiling is not None:
            check_number(torque_ceiling, "torque_ceiling", 1.0, 100.0, unit="(× the torque limit) or null",
                         where=where)
        if on_trip not in ("stop", "mark"):
            raise ConfigError(f"{self.name} plant: on_trip must be stop or mark, got {on_trip!r}")
        limit = robot.effort if torque_limit is None else np.asarray(torque_limit, dtype=float)
        # The drives' hard torque ceiling [N·m]: a run whose torque passes it is cut off there.
        self.ceiling = None if torque_ceiling is None else float(torque_ceiling) * np.asarray(limit, dtype=float)
        self.torque_ceiling, self.on_trip = torque_ceiling, on_trip

    # What a simulator supplies ------------------------------------------------------
    @abc.abstractmethod
    def _inverse(self, ref) -> np.ndarray:
        """The plant's exact torques along ``ref`` (a sampled trajectory), shape ``(K, dof)`` [N·m]."""

    @abc.abstractmethod
    def _reset(self, q0: np.ndarray, qd0: np.ndarray | None = None) -> None:
        """Put the simulated arm at ``q0`` [rad], at rest or (``qd0``) moving at ``qd0`` [rad/s]."""

    @abc.abstractmethod
    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        """Current joint positions [rad] and velocities [rad/s] (copies)."""

    @abc.abstractmethod
    def _step(self, command: np.ndarray) -> None:
        """Advance one physics step (``control_period / substeps``) under motor torques ``command`` [N·m]."""

    # The servo ------------------------------------------------------------------------
    @property
    def timestep(self) -> float:
        """Physics step [s]."""
        return self.control_period / self.substeps

    @property
    def reference_period(self) -> float:
        """The closed-loop servo reads the reference at every physics step."""
        return self.timestep if self.tracking == "closed-loop" else self.control_period

    def gains(self, q0) -> tuple[np.ndarray, np.ndarray]:
        """Servo gains ``(K_p [N·m/rad], K_d [N·m·s/rad])`` per joint at configuration ``q0``."""
        import pinocchio as pin

        inertia = np.diag(pin.crba(self.robot.model, self.robot.data, np.asarray(q0, dtype=float)))
        omega = 2 * np.pi * self.bandwidth_hz
        return inertia * omega ** 2, 2 * self.damping_ratio * inertia * omega

    def execute(self, trajectory: Trajectory) -> Measurement:
        ref, rng = self._begin(trajectory)
        if self.tracking == "ideal":
            tau, q = self._inverse(ref), ref.q
            over = self._over_ceiling(tau)
            if over is not None:
                tau, q = tau[:over + 1], q[:over + 1]
        else:
            tau, q = self._closed_loop(trajectory, ref)
        k = tau.shape[0]
        error = ref.q[:k] - q
        measurement = Measurement(
            t=ref.t[:k], q=q, tau=self.perturbation.sensor(tau, rng),
            info={"plant": self.name, "mode": self.tracking, "partial": k < ref.t.size,
                  "tracking_error_max": np.max(np.abs(error), axis=0).tolist(),
                  "tracking_error_rms": np.sqrt(np.mean(error ** 2, axis=0)).tolist()})
        if k < ref.t.size:                   # cut off at the torque ceiling
            j = int(np.argmax(np.abs(tau[-1]) / self.ceiling))
            raise DriveFault(f"{self.name} plant: {self.robot.joint_names[j]} torque {tau[-1, j]:.4g} N·m passed "
                             f"the ceiling {self.ceiling[j]:.4g} N·m (torque_ceiling {self.torque_ceiling:g} × "
                             f"the limit) at t = {ref.t[k - 1]:.4g} s: the run was cut off",
                             node=None, kind="over-torque", measurement=measurement)
        return measurement

    def _over_ceiling(self, tau) -> int | None:
        """First sample whose torque passes the ceiling, or None."""
        if self.ceiling is None:
            return None
        over = np.any(np.abs(tau) > self.ceiling, axis=-1)
        return int(np.argmax(over)) if np.any(over) else None

    def _closed_loop(self, trajectory, ref) -> tuple[np.ndarray, np.ndarray]:
        """Simulate the servo; return the torques and positions at the control instants."""
        h = self.timestep
        # The servo runs at the physics rate on the exact reference (a drive
        # interpolates its setpoints); it is sampled at the control period.
        fine = trajectory.at(np.arange(ref.t.size * self.substeps) * h)
        ff = inverse_dynamics(self.robot.model, self.robot.data, fine.q, fine.qd, fine.qdd)
        self.start_servo(ref.q[0], ref.qd[0])
        tau = np.empty_like(ref.q)
        measured_q = np.empty_like(ref.q)
        for i in range(fine.t.size):
            q, command = self.servo_step(fine.q[i], fine.qd[i], ff[i])
            if i % self.substeps == 0:
                k = i // self.substeps
                measured_q[k], tau[k] = q, command
                worst = float(np.max(np.abs(fine.q[i] - q)))
                if not np.all(np.isfinite(command)) or not worst <= DIVERGED:
                    raise PlantError(f"{self.name} plant: the simulation diverged at t = {ref.t[k]:.4g} s "
                                     f"(tracking error {worst:.3g} rad)")
                if self._over_ceiling(command) is not None:      # the drives cut the run off here
                    return tau[:k + 1], measured_q[:k + 1]
        return tau, measured_q

    # Step by step (what a drive simulator runs) -------------------------------------
    def start_servo(self, q0, qd0=None) -> None:
        """Put the arm at rest at ``q0`` [rad], gains for ``q0``, and hold it there for ``settle_s``
        with gravity-only feedforward; then, for a trajectory that starts moving, set it moving at
        ``qd0`` [rad/s] where it settled (the state a move before it hands over)."""
        q0 = np.asarray(q0, dtype=float)
        self._kp, self._kd = self.gains(q0)
        zero = np.zeros_like(q0)
        hold = inverse_dynamics(self.robot.model, self.robot.data, q0, zero, zero)[0]
        self._reset(q0)
        for _ in range(int(round(self.settle_s / self.timestep))):
            q, qd = self._state()
            self._step(hold + self._kp * (q0 - q) - self._kd * qd)
        if qd0 is not None and np.any(np.asarray(qd0) != 0.0):
            self._reset(self._state()[0], np.asarray(qd0, dtype=float))

    def servo_position(self) -> np.ndarray:
        """The simulated arm's joint positions now [rad]."""
        return self._state()[0]

    def true_torque(self, q, qd, qdd) -> np.ndarray:
        """The plant's exact joint torques at one state (rigid body, rotor, friction) [N·m]."""
        sample = _OneSample(np.atleast_2d(q), np.atleast_2d(qd), np.atleast_2d(qdd))
        return self._inverse(sample)[0]

    def servo_step(self, q_ref, qd_ref, feedforward) -> tuple[np.ndarray, np.ndarray]:
        """One physics step (``timestep``) of the servo on the reference ``q_ref`` [rad],
        ``qd_ref`` [rad/s] with ``feedforward`` torques [N·m]; return the joint positions at
        the start of the step and the motor command over it [N·m] (after :meth:`start_servo`)."""
        q, qd = self._state()
        command = feedforward + self._kp * (q_ref - q) + self._kd * (qd_ref - qd)
        self._step(command)
        return q, command

    def describe(self) -> dict:
        return {"name": self.name, "control_period": self.control_period, "seed": self.seed,
                "tracking": self.tracking, "substeps": self.substeps, "timestep": self.timestep,
                "bandwidth_hz": self.bandwidth_hz, "damping_ratio": self.damping_ratio,
                "settle_s": self.settle_s, "torque_ceiling": self.torque_ceiling, "on_trip": self.on_trip,
                "mismatch": self.perturbation.to_dict()}
