"""Cartesian paths followed by the tool frame, mapped to joint space by IK.

The paper's two paths (Sec. V-A, coordinates in the robot base frame, tool
orientation fixed and pointing down):

- ``line``: from (166.8, −464.7, 132.3) mm to (259.5, 420.1, 132.3) mm;
- ``cosine``: x = 350 + 150 cos(16 y) mm, y ∈ [−300, 300] mm with y in metres
  inside the cosine (16 y ∈ [−4.8, 4.8] rad), z = 40 mm.

s is the path's own parameter (the line's fraction; y for the cosine, mapped
linearly onto [0, 1]). IK is solved at ``samples`` points, each warm-started
from the previous one, and q(s) is the quintic spline through them.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from topto.core.errors import PathError
from topto.paths.spline import SplinePath

__all__ = ["CartesianPath", "line", "cosine", "TOOL_DOWN", "LINE_START", "LINE_END"]

#: Tool z axis along world −z: a rotation of π about world x.
TOOL_DOWN = np.diag([1.0, -1.0, -1.0])
LINE_START = (0.1668, -0.4647, 0.1323)   # [m]
LINE_END = (0.2595, 0.4201, 0.1323)      # [m]
#: Largest joint change between consecutive IK samples before we call it a branch jump [rad].
MAX_IK_STEP = 0.2


class CartesianPath(SplinePath):
    """The joint path of a robot's tool frame following ``points(s)`` at a fixed rotation.

    Args:
        robot: A loaded :class:`~topto.robots.robot.Robot`.
        points: ``points(s) -> (K, 3)`` tool positions [m] in the base frame.
        rotation: Tool frame rotation matrix (3, 3), fixed along the path.
        samples: IK points along s (≥ 6).
        name: Registry name for reports.
    """

    def __init__(self, robot, points: Callable[[np.ndarray], np.ndarray], rotation=TOOL_DOWN,
                 *, samples: int = 1001, name: str = "cartesian"):
        from topto.robots.robot import IKFailure

        if samples < 6:
            raise PathError(f"a Cartesian path needs at least 6 IK samples, got {samples}")
        if robot.dof < 6:
            raise PathError(f"{name} path: a Cartesian path at a fixed tool orientation needs at least "
                            f"6 joints; robot {robot.name} has {robot.dof} (use a joint waypoint file)")
        s = np.linspace(0.0, 1.0, int(samples))
        xyz = np.asarray(points(s), dtype=float)
        rotation = np.asarray(rotation, dtype=float)
        q = np.empty((s.size, robot.dof))
        guess = robot.ik_seed(xyz[0])
        for k, (sk, p) in enumerate(zip(s, xyz, strict=True)):
            try:
                q[k] = robot.ik(p, rotation, guess, max_iter=500 if k == 0 else 100)
            except IKFailure:
                raise PathError(f"{name} path: point s={sk:.4f} ({_mm(p)}) is unreachable "
                                f"by {robot.name} with the fixed tool orientation") from None
            bad = (q[k] < robot.position_lower - 1e-9) | (q[k] > robot.position_upper + 1e-9)
            if np.any(bad):
                j = int(np.argmax(bad))
                raise PathError(f"{name} path: point s={sk:.4f} ({_mm(p)}) needs joint "
                                f"{robot.joint_names[j]} at {q[k, j]:.3f} rad, outside its limits")
            if k and np.max(np.abs(q[k] - q[k - 1])) > MAX_IK_STEP:
                raise PathError(f"{name} path: point s={sk:.4f} ({_mm(p)}) is unreachable by "
                                f"{robot.name} along the path: IK jumps to another branch "
                                f"(at or near a singularity or the workspace boundary)")
            guess = q[k]
        super().__init__(s, q, robot.joint_names, name=name)
        from topto.paths.joint_file import check_within_limits

        check_within_limits(self, robot, f"{name} path")
        self.robot = robot
        self.points = points
        self.rotation = rotation

    def tool_error(self, s) -> np.ndarray:
        """Distance between the tool position at q(s) and the Cartesian target, per s [m]."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        target = np.asarray(self.points(s), dtype=float)
        qs = self.q(s)
        return np.array([np.linalg.norm(self.robot.fk(qk)[0] - tk) for qk, tk in zip(qs, target, strict=True)])

    def describe(self) -> dict:
        d = super().describe()
        d.update(kind="cartesian", robot=self.robot.name, ik_samples=int(self.knots_s.size))
        return d


def _mm(p) -> str:
    return "x={:.1f}, y={:.1f}, z={:.1f} mm".format(*(1000 * np.asarray(p)))


def line(robot, start=LINE_START, end=LINE_END, samples: int = 1001) -> CartesianPath:
    """The paper's straight line (or one from ``start`` to ``end`` [m]), tool down."""
    p0, p1 = np.asarray(start, float), np.asarray(end, float)
    if p0.shape != (3,) or p1.shape != (3,):
        raise PathError("line start and end must be 3-D points [m]")
    path = CartesianPath(robot, lambda s: p0 + np.outer(s, p1 - p0), TOOL_DOWN,
                         samples=samples, name="line")
    path.default_grid = (350, 500)        # paper Sec. V-A
    return path


def cosine(robot, samples: int = 2001) -> CartesianPath:
    """The paper's cosine curve x = 0.35 + 0.15 cos(16 y), y ∈ [−0.3, 0.3], z = 0.04 [m]."""

    def points(s):
        y = -0.3 + 0.6 * np.asarray(s, float)
        return np.column_stack([0.35 + 0.15 * np.cos(16.0 * y), y, np.full_like(y, 0.04)])

    path = CartesianPath(robot, points, TOOL_DOWN, samples=samples, name="cosine")
    path.default_grid = (550, 500)        # paper Sec. V-A
    return path
