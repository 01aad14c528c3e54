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

Tracking (``closed-loop`` servo or ``ideal``) is :class:`~topto.plants.servo.ServoPlant`'s.
"""

from __future__ import annotations

import copy
import os

import numpy as np

from topto.core.errors import RobotError, first_line
from topto.plants.mismatch import PAYLOAD_RADIUS
from topto.plants.servo import ServoPlant

__all__ = ["MujocoPlant"]


class MujocoPlant(ServoPlant):
    """A MuJoCo simulation of the robot with a mismatch profile (arguments: :class:`ServoPlant`)."""

    name = "mujoco"

    def __init__(self, robot, *, control_period: float = 1e-3, seed: int = 0, mismatch="none",
                 torque_limit=None, velocity_limit=None, tracking: str = "closed-loop",
                 substeps: int = 4, bandwidth_hz: float = 25.0, damping_ratio: float = 1.0,
                 settle_s: float = 0.2, torque_ceiling: float | None = 3.0, on_trip: str = "stop"):
        import mujoco

        self._mj = mujoco
        self._configure(robot, control_period, seed, mismatch, torque_limit, velocity_limit,
                        tracking, substeps, bandwidth_hz, damping_ratio, settle_s, torque_ceiling, on_trip)
        self._spec = self._build_spec()
        try:
            self.model = self._spec.compile()
        except ValueError as exc:
            raise RobotError(f"MuJoCo cannot compile {robot.urdf_path}: {first_line(exc)}") from None
        self.data = mujoco.MjData(self.model)
        # MuJoCo orders a branched tree's joints its own way: index its arrays by
        # joint name. Each joint has one qpos and one dof (revolute/prismatic only).
        names = sorted(self.model.joint(i).name for i in range(self.model.njnt))
        if names != sorted(robot.joint_names) or self.model.nq != self.model.nv:
            raise RobotError(f"MuJoCo's joints {names} differ from Pinocchio's {sorted(robot.joint_names)}")
        self._index = np.array([self.model.joint(name).dofadr[0] for name in robot.joint_names])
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
        spec.option.timestep = self.timestep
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

    # Simulation (what ServoPlant runs) -----------------------------------------------
    def _inverse(self, ref) -> np.ndarray:
        """Exact plant torques along the reference (rigid body, rotor, friction)."""
        m, d = self._inverse_model, self._inverse_data
        tau = np.empty_like(ref.q)
        for k in range(ref.t.size):
            d.qpos[self._index], d.qvel[self._index], d.qacc[self._index] = ref.q[k], ref.qd[k], ref.qdd[k]
            self._mj.mj_inverse(m, d)
            tau[k] = d.qfrc_inverse[self._index]
        return tau + self.perturbation.coulomb * np.sign(ref.qd)

    def _reset(self, q0, qd0=None) -> None:
        self._mj.mj_resetData(self.model, self.data)
        self.data.qpos[self._index] = q0
        if qd0 is not None:
            self.data.qvel[self._index] = qd0
        self._mj.mj_forward(self.model, self.data)

    def _state(self):
        return self.data.qpos[self._index], self.data.qvel[self._index]     # fancy indexing copies

    def _step(self, command) -> None:
        self.data.ctrl[:] = command
        self._mj.mj_step(self.model, self.data)

    # Description --------------------------------------------------------------------
    def describe(self) -> dict:
        return {**super().describe(), "mujoco_version": self._mj.__version__}

    def save_model(self, directory: str) -> list[str]:
        """The compiled model as MJCF (mismatch applied), loadable by MuJoCo alone."""
        from topto.core.files import atomic_write

        target = os.path.join(directory, "plant_model.xml")
        atomic_write(target, self._spec.to_xml())
        return [target]
