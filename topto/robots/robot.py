"""A loaded robot: its Pinocchio model, limits, forward and inverse kinematics.

Pinocchio is imported here only, and only when a robot is loaded.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from topto.core.cio import c_output_silenced
from topto.core.errors import RobotError, first_line, read_text
from topto.robots import RobotSpec, builtin_robot, resolve_package_uris

__all__ = ["Robot", "VisualShape", "load_robot", "IKFailure", "inverse_dynamics", "path_torque_terms"]


@dataclass(frozen=True)
class VisualShape:
    """One visual primitive of the URDF, fixed to a joint of the robot.

    Attributes:
        joint: Index into ``joint_names`` of the joint that moves it; −1: fixed to the base.
        kind: ``"box"``, ``"cylinder"`` or ``"sphere"``.
        size: Box: half sides (x, y, z) [m]; cylinder: (radius, half length along z) [m];
            sphere: (radius,) [m].
        placement: 4×4 pose of the shape in the frame of its joint (of the world for −1).
    """

    joint: int
    kind: str
    size: tuple[float, ...]
    placement: np.ndarray


class IKFailure(Exception):
    """Inverse kinematics did not converge (internal; paths turn it into PathError)."""


class Robot:
    """A kinematic and dynamic model of an arm, from a URDF.

    Attributes:
        name: Registry name, or the URDF file name.
        urdf_path: The URDF file.
        urdf_xml: The URDF text with ``package://`` URIs resolved (what plants load).
        model: The Pinocchio model (locked joints removed).
        joint_names: Names of the ``dof`` actuated joints.
        position_lower, position_upper: Joint position limits [rad].
        velocity: Joint velocity limits from the URDF [rad/s].
        effort: Joint effort limits from the URDF [N·m].
        armature: Reflected rotor inertia per joint [kg·m²] (from the spec; in ``model``).
        tool_frame: Frame followed by Cartesian paths.
        spec: The registry spec (None for a bare URDF path).
    """

    def __init__(self, urdf_path: str, *, name: str | None = None, tool_frame: str | None = None,
                 locked_joints=(), spec: RobotSpec | None = None):
        try:
            import pinocchio as pin
        except ImportError:
            raise RobotError("Pinocchio is needed to load robots: pip install pin") from None
        self._pin = pin
        text = read_text(urdf_path, "URDF file", RobotError)
        self.urdf_path = os.fspath(urdf_path)
        self.urdf_xml = resolve_package_uris(text, urdf_path)
        _check_xml(self.urdf_xml, urdf_path)
        try:
            with c_output_silenced():   # urdfdom logs its parse errors on stderr
                full = pin.buildModelFromXML(self.urdf_xml)
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError on bad URDFs
            raise RobotError(f"cannot parse URDF {urdf_path}: {first_line(exc)}") from None
        lock_ids = []
        for jn in locked_joints:
            if not full.existJointName(jn):
                raise RobotError(f"{urdf_path}: joint to lock '{jn}' does not exist")
            lock_ids.append(full.getJointId(jn))
        model = pin.buildReducedModel(full, lock_ids, pin.neutral(full)) if lock_ids else full
        self._full, self._lock_ids = full, lock_ids
        if model.nv == 0:
            raise RobotError(f"{urdf_path}: the URDF has no actuated joints")
        if model.nq != model.nv:
            raise RobotError(f"{urdf_path}: only revolute/prismatic joints are supported "
                             f"(nq={model.nq}, nv={model.nv})")
        _check_model(pin, model, urdf_path)
        armature = np.zeros(model.nv)
        if spec is not None and spec.armature is not None:
            armature = np.asarray(spec.armature, dtype=float)
            if armature.shape != (model.nv,) or np.any(armature < 0):
                raise RobotError(f"robot {spec.name}: armature needs {model.nv} values ≥ 0")
        model.armature = armature
        self.armature = armature
        self.model = model
        self.data = model.createData()
        self.name = name or os.path.splitext(os.path.basename(urdf_path))[0]
        self.spec = spec
        self.joint_names = tuple(model.names[i] for i in range(1, model.njoints))
        self.dof = model.nv
        self.position_lower = np.array(model.lowerPositionLimit, dtype=float)
        self.position_upper = np.array(model.upperPositionLimit, dtype=float)
        self.velocity = np.array(model.velocityLimit, dtype=float)
        self.effort = np.array(model.effortLimit, dtype=float)
        if tool_frame is None:
            tool_frame = model.frames[len(model.frames) - 1].name
        if not model.existFrame(tool_frame):
            raise RobotError(f"{urdf_path}: tool frame '{tool_frame}' does not exist")
        self.tool_frame = tool_frame
        self.tool_id = model.getFrameId(tool_frame)
        lo = np.where(np.isfinite(self.position_lower), self.position_lower, -np.pi)
        hi = np.where(np.isfinite(self.position_upper), self.position_upper, np.pi)
        self._q_mid = 0.5 * (lo + hi)

    # Kinematics ---------------------------------------------------------------
    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tool frame pose at ``q``: ``(position [m] (3,), rotation (3, 3))``."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        m = self.data.oMf[self.tool_id]
        return np.array(m.translation), np.array(m.rotation)

    def ik(self, position, rotation, q0, *, tol: float = 1e-10, max_iter: int = 200,
           damping: float = 1e-9) -> np.ndarray:
        """Joint positions putting the tool frame at ``(position [m], rotation)``.

        Damped least squares on the 6-D error ``log6(T(q)⁻¹ T_target)`` in the tool
        frame, started from ``q0``; converged when the error norm is below ``tol``
        ([m] and [rad] mixed, so 1e-10 keeps the position error far below 1e-6 m).

        Raises:
            IKFailure: no convergence in ``max_iter`` iterations.
        """
        pin = self._pin
        target = pin.SE3(np.asarray(rotation, float), np.asarray(position, float))
        q = np.array(q0, dtype=float)
        for it in range(max_iter):
            pin.framesForwardKinematics(self.model, self.data, q)
            err = pin.log6(self.data.oMf[self.tool_id].actInv(target)).vector
            if np.linalg.norm(err) < tol:
                return q
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.tool_id, pin.LOCAL)
            jjt = jac @ jac.T + damping * np.eye(6)
            step = jac.T @ np.linalg.solve(jjt, err)
            if self.dof > 6 and it == 0:
                # Redundant arm: one step towards the middle of the joint range in the
                # null space of the task per solve (the following iterations converge
                # on the task alone), so a path drifts away from joint limits.
                pinv = jac.T @ np.linalg.inv(jjt)
                step += (np.eye(self.dof) - pinv @ jac) @ (0.05 * (self._q_mid - q))
            # Limit the step so that a far start does not jump branches.
            norm = np.linalg.norm(step)
            if norm > 0.5:
                step *= 0.5 / norm
            q = pin.integrate(self.model, q, step)
        raise IKFailure(f"IK did not converge (error {np.linalg.norm(err):.2e})")

    def ik_seed(self, position) -> np.ndarray:
        """A start for IK of the first point of a path."""
        if self.spec is not None and self.spec.ik_seed is not None:
            return np.asarray(self.spec.ik_seed(position), dtype=float)
        return self._q_mid.copy()

    def joint_placements(self, q) -> np.ndarray:
        """World poses of every joint's frame and then the tool frame at ``q``: ``(dof + 1, 4, 4)``."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        poses = [self.data.oMi[i].homogeneous for i in range(1, self.model.njoints)]
        return np.array(poses + [self.data.oMf[self.tool_id].homogeneous])

    def visual_shapes(self) -> list[VisualShape]:
        """The URDF's visual boxes, cylinders and spheres, on the joints of ``model``.

        Meshes are left out before Pinocchio reads the URDF: their files are not copied into a
        run directory (a relative or moved one would fail to load), and reading them would
        open whatever file a URDF from elsewhere names.
        """
        pin = self._pin
        with c_output_silenced():
            geom = pin.buildGeomFromUrdfString(self._full, _without_meshes(self.urdf_xml), pin.GeometryType.VISUAL)
        if self._lock_ids:
            _, geom = pin.buildReducedModel(self._full, geom, self._lock_ids, pin.neutral(self._full))
        shapes = []
        for obj in geom.geometryObjects:
            g = obj.geometry
            kind = type(g).__name__.lower()
            if kind == "box":
                size = tuple(float(v) for v in g.halfSide)
            elif kind == "cylinder":
                size = (float(g.radius), float(g.halfLength))
            elif kind == "sphere":
                size = (float(g.radius),)
            else:
                continue
            shapes.append(VisualShape(int(obj.parentJoint) - 1, kind, size, np.array(obj.placement.homogeneous)))
        return shapes

    # Dynamics -----------------------------------------------------------------
    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """Joint torques ``τ = (M(q) + diag(armature)) q̈ + C(q, q̇) q̇ + g(q)`` [N·m], row-wise."""
        return inverse_dynamics(self.model, self.data, q, qd, qdd)

    def describe(self) -> dict:
        return {"name": self.name, "urdf": self.urdf_path, "dof": self.dof,
                "joint_names": list(self.joint_names), "tool_frame": self.tool_frame,
                "armature": self.armature.tolist()}


def inverse_dynamics(model, data, q, qd, qdd) -> np.ndarray:
    """RNEA of a Pinocchio ``model`` row by row: ``(K, dof)`` inputs → torques [N·m]."""
    import pinocchio as pin

    q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
    out = np.empty_like(q)
    for k in range(q.shape[0]):
        out[k] = pin.rnea(model, data, q[k], qd[k], qdd[k])
    return out


def path_torque_terms(model, data, q, dq, ddq) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(a, b, g)`` of a path at its points, each ``(K, dof)``: ``τ = a s̈ + b ṡ² + g`` [N·m].

    ``q, dq, ddq`` are the path's q(s), q′(s), q″(s); ``a = M q′`` (rotor inertia included),
    ``b = M q″ + C(q, q′) q′``, ``g`` gravity — all from RNEA.
    """
    zero = np.zeros_like(np.atleast_2d(q))
    g = inverse_dynamics(model, data, q, zero, zero)
    return inverse_dynamics(model, data, q, zero, dq) - g, inverse_dynamics(model, data, q, dq, ddq) - g, g


def _without_meshes(text: str) -> str:
    """The URDF ``text`` with every ``<visual>`` whose geometry is a ``<mesh>`` removed."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    for link in root.iter("link"):
        for visual in list(link.findall("visual")):
            if visual.find("geometry/mesh") is not None:
                link.remove(visual)
    return ET.tostring(root, encoding="unicode")


def _check_xml(text: str, path: str) -> None:
    """One-line RobotError for a file that is not a URDF at all."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotError(f"cannot parse URDF {path}: malformed XML ({exc})") from None
    if root.tag != "robot":
        raise RobotError(f"cannot parse URDF {path}: the root element is <{root.tag}>, not <robot>")


def _check_model(pin, model, path: str) -> None:
    """One-line RobotError for URDF values no arm has, which Pinocchio loads as they are and
    which would otherwise fail far from their cause (a traceback from a plant, or every
    waypoint "outside its limits"): a negative mass or inertia, a lower position limit
    above the upper one, a joint axis of zero length. Every joint here has one dof."""
    for k in range(1, model.njoints):
        body = model.inertias[k]
        eig = np.linalg.eigvalsh(np.asarray(body.inertia))
        if not (np.isfinite(body.mass) and body.mass >= 0 and np.all(np.isfinite(eig))
                and eig.min() >= -1e-12 * max(1.0, np.abs(eig).max())):
            raise RobotError(f"{path}: the child link of joint {model.names[k]} (with the links fixed to it) "
                             f"has mass {body.mass:g} kg and principal inertias "
                             f"{', '.join(f'{v:.3g}' for v in eig)} kg·m²; a mass or inertia cannot be negative")
    lower, upper = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    if np.any(lower > upper):
        j = int(np.argmax(lower > upper))
        raise RobotError(f"{path}: joint {model.names[j + 1]} has its lower position limit {lower[j]:g} "
                         f"above its upper one {upper[j]:g}")
    moves = np.linalg.norm(pin.computeJointJacobians(model, model.createData(), pin.neutral(model)), axis=0)
    if np.any(moves == 0):
        raise RobotError(f"{path}: joint {model.names[int(np.argmin(moves)) + 1]} moves nothing (its axis is zero)")


def load_robot(name_or_path: str, registry=None) -> Robot:
    """Load a robot by name (``topto6``, ``iiwa``, ``panda``…) or URDF path.

    Args:
        name_or_path: A robot name or a URDF file.
        registry: Where names are looked up: anything with ``get("robot", name)``
            returning a :class:`~topto.robots.RobotSpec` (topto's plugin registry);
            None: the robots bundled with topto only.
    """
    text = os.fspath(name_or_path)
    looks_like_file = text.lower().endswith((".urdf", ".xml")) or os.sep in text
    if looks_like_file:
        if not os.path.isfile(text):
            raise RobotError(f"URDF file not found: {text}")
        return Robot(text)
    if registry is None:
        spec = builtin_robot(text)
    else:
        spec = registry.get("robot", text)
    return Robot(spec.urdf_path(), name=spec.name, tool_frame=spec.tool_frame,
                 locked_joints=spec.locked_joints, spec=spec)
