"""``mujoco``: the arm simulated in MuJoCo, tracking the reference with a servo controller.

The model is built from the robot's own URDF (MjSpec), so the simulated arm is
the nominal one until a mismatch profile perturbs it. What topto changes, and why:

- URDF joint damping/friction are zeroed: the nominal model is rigid-body dynamics
  plus rotor inertia; friction comes only from the mismatch profile.
- Joint limits and contacts are disabled: topto checks limits before execution,
  and an arm following a path has no contacts to simulate.
- Fixed links are fused into their joint's body, so the profile's link errors act
  on exactly what the Pinocchio model calls one body.
- One motor (gear 1) per joint: its force is the joint torque. MuJoCo's clamp of
  the actuator force at the URDF effort is lifted: torques above the limit must
  be measurable, as on a drive whose peak torque exceeds its rated torque.

Closed-loop tracking (the default) runs a servo at the physics rate (``substeps``
per control period, as a drive's inner loop runs faster than its setpoints):
``τ = τ_ff + K_p (q_ref − q) + K_d (q̇_ref − q̇)``, with ``τ_ff`` the nominal
model's inverse dynamics along the reference; positions and torques are sampled
at each control instant. The gains
put each joint at ``bandwidth_hz`` with ``damping_ratio`` on the nominal inertia
seen by the joint at the start of the path: ``K_p = I ω²``, ``K_d = 2 ζ I ω``. The
measured torque is the command read through the profile's biased, noisy sensor.
``ideal`` tracking returns the plant's exact inverse dynamics along the reference.
"""

from __future__ import annotations

import copy
import os

import numpy as np

from ..errors import ConfigError, PlantError, RobotError, first_line
from ..measurement import Measurement
from ..mismatch import PAYLOAD_RADIUS
from ..robot import inverse_dynamics
from ..trajectory import Trajectory
from .base import SimulatedPlant, check_period_and_seed, realise_mismatch

__all__ = ["MujocoPlant", "TRACKING_MODES"]

TRACKING_MODES = ("closed-loop", "ideal")
#: Tracking error above which a closed-loop run is stopped as diverged [rad].
DIVERGED = 0.5


class MujocoPlant(SimulatedPlant):
    """A MuJoCo simulation of the robot with a mismatch profile.

    Args:
        robot: A loaded :class:`~topto.robot.Robot` (its URDF is simulated).
        control_period: Servo and measurement period [s] (1 ms in the paper).
        seed: Seed of the torque-sensor noise (one stream per execution).
        mismatch: Mismatch profile (name, TOML file or object); ``none``: the nominal model.
        torque_limit, velocity_limit: Per-joint limits that relative profiles refer to.
        tracking: ``closed-loop`` (servo with feedback) or ``ideal`` (exact inverse dynamics).
        substeps: Physics steps per control period (timestep = period / substeps).
        bandwidth_hz: Position-loop bandwidth of the servo [Hz].
        damping_ratio: Damping ratio of the servo [-].
        settle_s: Time the servo holds the start pose before the trajectory starts [s]
            (not measured), so the run starts from rest under the plant's own gravity.
    """

    name = "mujoco"

    def __init__(self, robot, *, control_period: float = 1e-3, seed: int = 0, mismatch="none",
                 torque_limit=None, velocity_limit=None, tracking: str = "closed-loop",
                 substeps: int = 4, bandwidth_hz: float = 25.0, damping_ratio: float = 1.0,
                 settle_s: float = 0.2):
        import mujoco

        self._mj = mujoco
        self.control_period, self.seed = check_period_and_seed(self.name, control_period, seed)
        if tracking not in TRACKING_MODES:
            raise ConfigError(f"mujoco plant: tracking must be one of {', '.join(TRACKING_MODES)}, "
                              f"got {tracking!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 1000:
            raise ConfigError(f"mujoco plant: substeps must be an integer in [1, 1000], got {substeps!r}")
        for key, value, top in (("bandwidth_hz", bandwidth_hz, 0.2 / self.control_period),
                                ("damping_ratio", damping_ratio, 10.0), ("settle_s", settle_s, 10.0)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)
            if not ok or value < 0 or value > top or (key != "settle_s" and value == 0):
                raise ConfigError(f"mujoco plant: {key} must be a number in (0, {top:g}], got {value!r}")
        self.robot = robot
        self.tracking, self.substeps = tracking, substeps
        self.bandwidth_hz, self.damping_ratio, self.settle_s = (float(bandwidth_hz), float(damping_ratio),
                                                                float(settle_s))
        self.perturbation = realise_mismatch(mismatch, robot, torque_limit, velocity_limit)
        self._spec = self._build_spec()
        try:
            self.model = self._spec.compile()
        except ValueError as exc:
            raise RobotError(f"MuJoCo cannot compile {robot.urdf_path}: {first_line(exc)}") from None
        self.data = mujoco.MjData(self.model)
        # Joint order of the model = the robot's (checked by name).
        names = [self.model.joint(i).name for i in range(self.model.njnt)]
        if names != list(robot.joint_names):
            raise RobotError(f"MuJoCo's joints {names} differ from Pinocchio's {list(robot.joint_names)}")
        self.dof = self.model.nv
        # Ideal tracking: the same plant without the Coulomb constraint, added analytically.
        self._inverse_model = copy.copy(self.model)
        self._inverse_model.dof_frictionloss[:] = 0.0
        self._inverse_data = mujoco.MjData(self._inverse_model)

    # Model ----------------------------------------------------------------------
    def _build_spec(self):
        mj = self._mj
        robot, p = self.robot, self.perturbation
        spec = mj.MjSpec.from_string(robot.urdf_xml)
        spec.meshdir = os.path.dirname(os.path.abspath(robot.urdf_path))
        spec.modelname = f"{robot.name}-{p.profile}"
        spec.compiler.inertiafromgeom = mj.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
        for eq in list(spec.equalities):          # mimic joints (locked by topto)
            spec.delete(eq)
        locked = robot.spec.locked_joints if robot.spec is not None else ()
        for name in locked:
            spec.delete(spec.joint(name))
        for body in spec.bodies:
            # A massless link with rotational inertia (panda_link8 …) counts in
            # Pinocchio's model; MuJoCo would drop it: give it a negligible mass.
            rotational = np.any(np.nan_to_num(body.fullinertia)) or np.any(body.inertia)
            if body.name != "world" and body.mass == 0 and rotational:
                body.mass = 1e-12
        spec.fuse_static()
        spec.option.timestep = self.control_period / self.substeps
        spec.option.integrator = mj.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.disableflags |= int(mj.mjtDisableBit.mjDSBL_CONTACT) | int(mj.mjtDisableBit.mjDSBL_LIMIT)
        for k, name in enumerate(robot.joint_names):
            joint = spec.joint(name)
            if joint is None:
                raise RobotError(f"MuJoCo did not import joint {name} of {robot.urdf_path}")
            joint.armature = float(p.armature[k])
            joint.damping = np.array([p.damping[k], 0.0, 0.0])
            joint.frictionloss = float(p.coulomb[k])
            joint.stiffness = np.zeros(3)
            # MuJoCo clamps a joint's actuator force to the URDF effort: lift the clamp,
            # since the point is to measure torques above the limit.
            joint.actfrclimited = mj.mjtLimited.mjLIMITED_FALSE
            body = joint.parent
            body.mass = body.mass * float(p.mass_scale[k])
            if np.all(np.isfinite(body.fullinertia)) and np.any(body.fullinertia):
                body.fullinertia = body.fullinertia * float(p.inertia_scale[k])
            else:
                body.inertia = body.inertia * float(p.inertia_scale[k])
            motor = spec.add_actuator(name=f"motor_{name}", target=name,
                                      trntype=mj.mjtTrn.mjTRN_JOINT)
            motor.set_to_motor()
        if p.payload > 0:
            frame = robot.model.frames[robot.tool_id]
            parent = spec.joint(robot.joint_names[frame.parentJoint - 1]).parent
            centre = frame.placement.act(np.asarray(p.payload_offset, dtype=float))
            inertia = 0.4 * p.payload * PAYLOAD_RADIUS ** 2
            payload = parent.add_body(name="topto_payload", pos=centre)
            payload.mass, payload.ipos = p.payload, np.zeros(3)
            payload.inertia, payload.explicitinertial = np.full(3, inertia), True
        return spec

    # Execution --------------------------------------------------------------------
    def execute(self, trajectory: Trajectory) -> Measurement:
        ref, rng = self._begin(trajectory)
        if self.tracking == "ideal":
            tau, q = self._inverse(ref), ref.q
        else:
            tau, q = self._closed_loop(trajectory, ref)
        error = ref.q - q
        return Measurement(
            t=ref.t, q=q, tau=self.perturbation.sensor(tau, rng),
            info={"plant": self.name, "mode": self.tracking,
                  "tracking_error_max": np.max(np.abs(error), axis=0).tolist(),
                  "tracking_error_rms": np.sqrt(np.mean(error ** 2, axis=0)).tolist()})

    def _inverse(self, ref) -> np.ndarray:
        """Exact plant torques along the reference (rigid body, rotor, friction)."""
        m, d = self._inverse_model, self._inverse_data
        tau = np.empty_like(ref.q)
        for k in range(ref.t.size):
            d.qpos[:], d.qvel[:], d.qacc[:] = ref.q[k], ref.qd[k], ref.qdd[k]
            self._mj.mj_inverse(m, d)
            tau[k] = d.qfrc_inverse
        return tau + self.perturbation.coulomb * np.sign(ref.qd)

    def gains(self, q0) -> tuple[np.ndarray, np.ndarray]:
        """Servo gains ``(K_p [N·m/rad], K_d [N·m·s/rad])`` per joint at configuration ``q0``."""
        import pinocchio as pin

        inertia = np.diag(pin.crba(self.robot.model, self.robot.data, np.asarray(q0, dtype=float)))
        omega = 2 * np.pi * self.bandwidth_hz
        return inertia * omega ** 2, 2 * self.damping_ratio * inertia * omega

    def _closed_loop(self, trajectory, ref) -> tuple[np.ndarray, np.ndarray]:
        """Simulate the servo; return the torques and positions at the control instants."""
        mj, m, d = self._mj, self.model, self.data
        # The servo runs at the physics rate on the exact reference (a drive
        # interpolates its setpoints); it is sampled at the control period.
        h = self.control_period / self.substeps
        fine = trajectory.at(np.arange(ref.t.size * self.substeps) * h)
        ff = inverse_dynamics(self.robot.model, self.robot.data, fine.q, fine.qd, fine.qdd)
        kp, kd = self.gains(ref.q[0])
        mj.mj_resetData(m, d)
        d.qpos[:] = ref.q[0]
        mj.mj_forward(m, d)
        hold = inverse_dynamics(self.robot.model, self.robot.data, ref.q[0], 0 * ref.q[0], 0 * ref.q[0])[0]
        for _ in range(int(round(self.settle_s / h))):
            d.ctrl[:] = hold + kp * (fine.q[0] - d.qpos) - kd * d.qvel
            mj.mj_step(m, d)
        tau = np.empty_like(ref.q)
        q = np.empty_like(ref.q)
        for i in range(fine.t.size):
            error = fine.q[i] - d.qpos
            command = ff[i] + kp * error + kd * (fine.qd[i] - d.qvel)
            if i % self.substeps == 0:
                k = i // self.substeps
                q[k], tau[k] = d.qpos, command
                worst = float(np.max(np.abs(error)))
                if not np.all(np.isfinite(command)) or not worst <= DIVERGED:
                    raise PlantError(f"mujoco plant: the simulation diverged at t = {ref.t[k]:.4g} s "
                                     f"(tracking error {worst:.3g} rad)")
            d.ctrl[:] = command
            mj.mj_step(m, d)
        return tau, q

    # Description --------------------------------------------------------------------
    def describe(self) -> dict:
        kp, kd = self.gains(np.clip(np.zeros(self.model.nv), self.robot.position_lower,
                                    self.robot.position_upper))
        return {"name": self.name, "control_period": self.control_period, "seed": self.seed,
                "tracking": self.tracking, "substeps": self.substeps,
                "timestep": self.model.opt.timestep, "bandwidth_hz": self.bandwidth_hz,
                "damping_ratio": self.damping_ratio, "settle_s": self.settle_s,
                "mujoco_version": self._mj.__version__,
                "mismatch": self.perturbation.to_dict()}

    def save_model(self, directory: str) -> list[str]:
        """The compiled model as MJCF (mismatch applied), loadable by MuJoCo alone."""
        from ..rundir import atomic_write

        target = os.path.join(directory, "plant_model.xml")
        atomic_write(target, self._spec.to_xml())
        return [target]
