"""``pybullet``: the arm simulated in PyBullet, tracking the reference with a servo controller.

PyBullet loads a URDF that topto writes from the robot's own: the same joints,
origins and axes, with each moving joint's link carrying the inertia of
everything rigidly attached to it, perturbed by the mismatch profile exactly as
:func:`~topto.plants.mismatch.perturbed_model` does (payload included), so
the three simulated plants share one realisation. What topto changes, and why:

- PyBullet's defaults are undone: gravity is set (it starts at zero); the velocity
  motor every joint gets is disabled (it would hold the joint); the URDF's
  inertias are used (``URDF_USE_INERTIA_FROM_FILE``; PyBullet would recompute them
  from the collision shapes); link and joint damping are zeroed (PyBullet adds
  0.04 by default).
- Collision and visual shapes and transmissions are dropped, revolute joints
  become continuous, prismatic joints lose their limit constraint and locked
  joints become fixed, as in the MuJoCo plant: topto checks limits before
  execution and an arm following a path has no contacts to simulate.
- Rotor inertia (armature) and drive friction are not in PyBullet's multibody, so
  topto applies them at the drive: with ``M`` and the bias forces ``h`` from
  PyBullet at the current state, ``(M + A) q̈ = τ − h − B q̇ − f``, and PyBullet is
  stepped under the gearbox output torque ``τ − A q̈ − B q̇ − f``, which makes its
  own integration produce exactly that ``q̈``. Coulomb friction ``f`` is solved
  implicitly per joint (the joint sticks when the friction can stop it within the
  step), as MuJoCo's friction-loss constraint does; an explicit ``F_c sign(q̇)``
  would chatter at the 0.25 ms step.

Tracking (``closed-loop`` servo or ``ideal``) is :class:`~topto.plants.servo.ServoPlant`'s.
"""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET

import numpy as np

from topto.core.cio import c_output_silenced
from topto.core.errors import RobotError
from topto.plants.mismatch import perturbed_model
from topto.plants.servo import ServoPlant

__all__ = ["PybulletPlant", "plant_urdf"]


def plant_urdf(robot, model) -> str:
    """The URDF PyBullet simulates: ``robot``'s kinematics with the inertias of Pinocchio ``model``.

    ``model`` is the robot's (possibly perturbed) Pinocchio model; the inertia of
    joint k's body is written on the child link of joint k, in that link's frame
    (which is the joint frame), and every other link is massless.
    """
    root = ET.fromstring(robot.urdf_xml)
    moving = {name: k for k, name in enumerate(robot.joint_names)}
    child_of = {}
    # Direct children only: a <transmission> holds <joint> elements of its own.
    for joint in root.findall("joint"):
        name = joint.get("name")
        for tag in ("dynamics", "mimic", "safety_controller", "calibration"):
            for element in joint.findall(tag):
                joint.remove(element)
        if name in moving:
            if joint.get("type") == "revolute":
                joint.set("type", "continuous")
            elif joint.get("type") == "prismatic":
                # PyBullet adds a limit constraint only when lower ≤ upper.
                limit = joint.find("limit")
                if limit is None:
                    limit = ET.SubElement(joint, "limit", effort="0", velocity="0")
                limit.set("lower", "1")
                limit.set("upper", "-1")
            child_of[joint.find("child").get("link")] = moving[name]
        else:
            joint.set("type", "fixed")
    for transmission in root.findall("transmission"):
        root.remove(transmission)
    for link in root.findall("link"):
        for tag in ("inertial", "visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
        k = child_of.get(link.get("name"))
        mass, lever, inertia = 0.0, np.zeros(3), np.zeros((3, 3))
        if k is not None:
            body = model.inertias[k + 1]
            mass, lever, inertia = float(body.mass), np.asarray(body.lever), np.asarray(body.inertia)
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "origin", xyz=" ".join(f"{v:.17g}" for v in lever), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=f"{mass:.17g}")
        ET.SubElement(inertial, "inertia", **{
            key: f"{inertia[i, j]:.17g}" for key, (i, j) in
            (("ixx", (0, 0)), ("ixy", (0, 1)), ("ixz", (0, 2)),
             ("iyy", (1, 1)), ("iyz", (1, 2)), ("izz", (2, 2)))})
    return ET.tostring(root, encoding="unicode")


class PybulletPlant(ServoPlant):
    """A PyBullet simulation of the robot with a mismatch profile (arguments: :class:`ServoPlant`)."""

    name = "pybullet"

    def __init__(self, robot, *, control_period: float = 1e-3, seed: int = 0, mismatch="none",
                 torque_limit=None, velocity_limit=None, tracking: str = "closed-loop",
                 substeps: int = 4, bandwidth_hz: float = 25.0, damping_ratio: float = 1.0,
                 settle_s: float = 0.2, torque_ceiling: float | None = 3.0, on_trip: str = "stop"):
        with c_output_silenced((1, 2)):     # PyBullet prints its build time and argv[0]
            import pybullet
            from pybullet_utils.bullet_client import BulletClient

        self._configure(robot, control_period, seed, mismatch, torque_limit, velocity_limit,
                        tracking, substeps, bandwidth_hz, damping_ratio, settle_s, torque_ceiling, on_trip)
        self._pb = pybullet
        self._model = perturbed_model(robot, self.perturbation)
        self._urdf = plant_urdf(robot, self._model)
        self.dof = robot.dof
        self._client = None
        with c_output_silenced((1, 2)):
            client = BulletClient(connection_mode=pybullet.DIRECT)
        self._client = client
        try:
            with tempfile.TemporaryDirectory(prefix="topto-pybullet-") as tmp:
                path = os.path.join(tmp, f"{robot.name}.urdf")
                with open(path, "w", encoding="utf-8") as f:
                    f.write(self._urdf)
                with c_output_silenced((1, 2)):
                    self._body = client.loadURDF(path, useFixedBase=True,
                                                 flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        except (pybullet.error, OSError) as exc:
            self.close()
            raise RobotError(f"PyBullet cannot load {robot.urdf_path}: {exc}") from None
        # PyBullet's joint indices of the robot's joints, in the robot's order.
        movable = {}
        for j in range(client.getNumJoints(self._body)):
            info = client.getJointInfo(self._body, j)
            if info[2] != pybullet.JOINT_FIXED:
                movable[info[1].decode()] = j
        if sorted(movable) != sorted(robot.joint_names):
            self.close()
            raise RobotError(f"PyBullet's joints {sorted(movable)} differ from Pinocchio's "
                             f"{sorted(robot.joint_names)}")
        self._joints = [movable[name] for name in robot.joint_names]
        # calculateInverseDynamics/MassMatrix take and return PyBullet's order (by index).
        order = sorted(self._joints)
        self._to_pb = np.array([self._joints.index(j) for j in order])   # robot → PyBullet
        self._from_pb = np.argsort(self._to_pb)                          # PyBullet → robot
        client.setGravity(*np.asarray(robot.model.gravity.linear, dtype=float))
        client.setPhysicsEngineParameter(fixedTimeStep=self.timestep, numSubSteps=0)
        for link in range(-1, client.getNumJoints(self._body)):
            client.changeDynamics(self._body, link, linearDamping=0.0, angularDamping=0.0,
                                  jointDamping=0.0, maxJointVelocity=1e4)
        client.setJointMotorControlArray(self._body, self._joints, pybullet.VELOCITY_CONTROL,
                                         forces=[0.0] * self.dof)
        self._armature = np.asarray(self.perturbation.armature, dtype=float)
        self._zeros = [0.0] * self.dof

    # PyBullet's dynamics in the robot's joint order ----------------------------------
    def _bias(self, q, qd, qdd=None) -> np.ndarray:
        """PyBullet's inverse dynamics (no rotor, no friction) [N·m]."""
        pb = lambda v: np.asarray(v, dtype=float)[self._to_pb].tolist()  # noqa: E731
        tau = self._client.calculateInverseDynamics(self._body, pb(q), pb(qd),
                                                    self._zeros if qdd is None else pb(qdd))
        return np.asarray(tau)[self._from_pb]

    def _mass(self, q) -> np.ndarray:
        m = np.asarray(self._client.calculateMassMatrix(self._body, np.asarray(q)[self._to_pb].tolist()))
        return m[np.ix_(self._from_pb, self._from_pb)]

    # Simulation (what ServoPlant runs) -----------------------------------------------
    def _inverse(self, ref) -> np.ndarray:
        """Exact plant torques along the reference: PyBullet's rigid body + rotor + friction."""
        tau = np.array([self._bias(ref.q[k], ref.qd[k], ref.qdd[k]) for k in range(ref.t.size)])
        return tau + self._armature * ref.qdd + self.perturbation.friction(ref.qd)

    def _reset(self, q0, qd0=None) -> None:
        qd0 = np.zeros(len(self._joints)) if qd0 is None else qd0
        for joint, value, speed in zip(self._joints, q0, qd0, strict=False):
            self._client.resetJointState(self._body, joint, float(value), float(speed))

    def _state(self):
        states = self._client.getJointStates(self._body, self._joints)
        return (np.array([s[0] for s in states]), np.array([s[1] for s in states]))

    def _step(self, command) -> None:
        q, qd = self._state()
        p, h = self.perturbation, self.timestep
        inertia = self._mass(q) + np.diag(self._armature)          # M + A
        rhs = command - self._bias(q, qd) - p.damping * qd
        free = np.linalg.solve(inertia, rhs)
        # Coulomb friction, implicit per joint: the torque that would stop the
        # joint within this step, capped at the friction level.
        friction = np.clip(np.diag(inertia) * (qd + h * free) / h, -p.coulomb, p.coulomb)
        qdd = np.linalg.solve(inertia, rhs - friction)
        link_torque = command - self._armature * qdd - p.damping * qd - friction
        self._client.setJointMotorControlArray(self._body, self._joints, self._pb.TORQUE_CONTROL,
                                               forces=link_torque.tolist())
        self._client.stepSimulation()

    # Description ---------------------------------------------------------------------
    def describe(self) -> dict:
        return {**super().describe(), "pybullet_api_version": self._pb.getAPIVersion()}

    def save_model(self, directory: str) -> list[str]:
        """The URDF PyBullet simulates (mismatch applied), with rotor inertia and friction noted in it."""
        from topto.core.files import atomic_write

        p = self.perturbation
        note = ("<!-- Written by topto's pybullet plant: load with useFixedBase=True and "
                "URDF_USE_INERTIA_FROM_FILE. Applied by topto at the drives (not in this file): "
                f"armature [kg m^2] {p.armature.tolist()}, viscous [N m s/rad] {p.damping.tolist()}, "
                f"Coulomb [N m] {p.coulomb.tolist()}. -->\n")
        target = os.path.join(directory, "plant_model.urdf")
        atomic_write(target, note + self._urdf)
        return [target]

    def close(self) -> None:
        super().close()
        if self._client is not None:
            try:
                self._client.disconnect()
            except self._pb.error:   # already disconnected
                pass
            self._client = None
