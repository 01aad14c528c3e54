"""Robot descriptions: the bundled ``topto6`` arm and the URDFs shipped with pybullet.

A robot is named by a registered :class:`RobotSpec` (``topto6``, ``iiwa``,
``panda``, or one a plugin adds) or given as a URDF file path.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import TYPE_CHECKING

from topto.core.errors import RobotError, UnknownNameError

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import ArrayLike

__all__ = ["RobotSpec", "bundled_urdf", "pybullet_data_urdf", "resolve_package_uris",
           "BUILTIN_ROBOTS", "builtin_robot", "PAPER_ACCELERATION", "PAPER_TORQUE", "TOPTO6_ARMATURE"]

#: Paper Sec. V-A: joint acceleration limits ±[50, 42, 70, 80, 80, 80] rad/s².
PAPER_ACCELERATION = (50.0, 42.0, 70.0, 80.0, 80.0, 80.0)
#: Paper Sec. V-A: torque limits ±[104, 103, 35, 8, 6.5, 6.5] N·m.
PAPER_TORQUE = (104.0, 103.0, 35.0, 8.0, 6.5, 6.5)
#: Reflected rotor inertia of topto6's drives [kg·m²]. Chosen so that the nominal
#: model's step-1 peaks sit just under the limits (joints 2–3) and the limits bind
#: through speed-dependent torques: a joint whose inertia × acceleration limit
#: exceeds its torque limit turns the torque limit into an acceleration limit at
#: every speed, which no marking of states can remove (the loop then walls off
#: the grid; seen with joint 3 at 0.4 kg·m²).
TOPTO6_ARMATURE = (0.7, 1.35, 0.12, 0.03, 0.03, 0.02)


@dataclass(frozen=True)
class RobotSpec:
    """How to load a robot.

    Attributes:
        name: Registry name.
        urdf: Absolute path of the URDF, or a zero-argument callable returning it
            (so that a data package is located only when the robot is used).
        tool_frame: Frame followed by Cartesian paths.
        locked_joints: Joints held at 0 and removed from the model (e.g. gripper fingers).
        acceleration: Default joint acceleration limits [rad/s²] (None: must be given).
        torque: Default torque limits [N·m] (None: the URDF's effort limits).
        armature: Reflected rotor inertia of each joint's motor and gearbox [kg·m²]
            (URDF cannot express it; None: 0). Part of the nominal model: the
            torque at a motor is the link torque plus ``armature · q̈``.
        ik_seed: Callable ``seed(p) -> q`` giving an IK start for the first point ``p``
            [m] of a Cartesian path, or None for the middle of the joint range.
        summary: One line for ``topto robots``/reports.
    """

    name: str
    urdf: str | Callable[[], str]
    tool_frame: str
    locked_joints: tuple[str, ...] = ()
    acceleration: tuple[float, ...] | None = None
    torque: tuple[float, ...] | None = None
    armature: tuple[float, ...] | None = None
    ik_seed: Callable[[np.ndarray], ArrayLike] | None = None
    summary: str = ""

    def urdf_path(self) -> str:
        path = self.urdf() if callable(self.urdf) else self.urdf
        return os.fspath(path)


def bundled_urdf(filename: str) -> str:
    """Path of a URDF bundled in ``topto/robots``."""
    return os.fspath(FsPath(__file__).with_name(filename))


def pybullet_data_urdf(relative: str):
    """A callable locating ``relative`` inside the ``pybullet_data`` package."""

    def locate() -> str:
        try:
            import pybullet_data  # data only: does not import the pybullet simulator
        except ImportError:
            raise RobotError(f"robot URDF {relative} ships with pybullet: pip install pybullet") from None
        return os.path.join(pybullet_data.getDataPath(), relative)

    return locate


def _topto6_seed(p):
    import math
    yaw = math.atan2(p[1], p[0])
    # Elbow up, wrist pitched so that the tool points down (q2 + q3 + q5 = π/2).
    return [yaw, 0.3, 0.9, 0.0, math.pi / 2 - 1.2, -yaw]


BUILTIN_ROBOTS = (
    RobotSpec(
        name="topto6",
        urdf=bundled_urdf("topto6.urdf"),
        tool_frame="tool0",
        acceleration=PAPER_ACCELERATION,
        torque=PAPER_TORQUE,
        # Rotor inertia × gear ratio² of typical 400 W / 200 W / 50 W servo motors
        # behind 100:1–160:1 gearboxes; it dominates the inertia felt by joints 1–3.
        armature=TOPTO6_ARMATURE,
        ik_seed=_topto6_seed,
        summary="bundled 6-axis 3 kg-payload industrial arm (primitive geometry)",
    ),
    RobotSpec(
        name="iiwa",
        urdf=pybullet_data_urdf("kuka_iiwa/model.urdf"),
        tool_frame="lbr_iiwa_link_7",
        # KUKA does not publish acceleration limits; these are common planning values.
        acceleration=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
        torque=(320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0),
        summary="KUKA LBR iiwa 14 (pybullet_data kuka_iiwa/model.urdf)",
    ),
    RobotSpec(
        name="panda",
        urdf=pybullet_data_urdf("franka_panda/panda.urdf"),
        tool_frame="panda_grasptarget",
        locked_joints=("panda_finger_joint1", "panda_finger_joint2"),
        # Franka's datasheet joint acceleration limits.
        acceleration=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
        summary="Franka Emika Panda arm, fingers locked (pybullet_data franka_panda/panda.urdf)",
    ),
)


_PACKAGE_URI = re.compile(r"package://([^/\"'<>\s]+)/([^\"'<>\s]*)")


def builtin_robot(name: str) -> RobotSpec:
    """The bundled robot ``name`` (plugin robots are looked up through the registry).

    Raises:
        UnknownNameError: not a bundled robot (with a "did you mean").
    """
    for spec in BUILTIN_ROBOTS:
        if spec.name == name:
            return spec
    raise UnknownNameError("robot", name, [spec.name for spec in BUILTIN_ROBOTS])


def _package_root(name: str, start: FsPath) -> FsPath | None:
    """Directory that ``package://name/`` stands for, searching up from ``start``.

    A directory whose ``package.xml`` declares ``name`` is the package; otherwise an
    ancestor containing a directory called ``name`` (ROS layout, and pybullet_data's
    ``package://meshes/...`` relative use).
    """
    for folder in (start, *start.parents):
        manifest = folder / "package.xml"
        if manifest.is_file():
            try:
                text = manifest.read_text(errors="replace")
            except OSError:
                text = ""
            if re.search(rf"<name>\s*{re.escape(name)}\s*</name>", text):
                return folder
        if (folder / name).is_dir():
            return folder / name
    return None


def resolve_package_uris(urdf_text: str, urdf_path: str) -> str:
    """Replace every ``package://NAME/rest`` URI by an absolute file path.

    Raises:
        RobotError: a package that cannot be found from the URDF's folder.
    """
    start = FsPath(urdf_path).resolve().parent

    def repl(match: re.Match) -> str:
        root = _package_root(match.group(1), start)
        if root is None:
            raise RobotError(f"{urdf_path}: cannot resolve package://{match.group(1)}/ "
                             f"(no folder '{match.group(1)}' or package.xml naming it above {start})")
        return os.fspath(root / match.group(2))

    return _PACKAGE_URI.sub(repl, urdf_text)
