"""A robot program: joint-space moves, one waypoint file each, run as one path without stopping.

``topto plan --path PROGRAM`` takes a folder of waypoint files (``.csv``/``.json``, run in the
order of their names) or a ``.toml`` file listing them::

    # program.toml: paths relative to this file
    paths = ["approach.csv", "transfer.csv", "retract.csv"]

Each move must start where the one before it ends (its first waypoint is the other's last,
to 1e-6 rad). A folder's files run in the order of their names, numbers read as numbers
(``2_b.csv`` before ``10_a.csv``). The program spaces all waypoints by their distance in joint
space: a move's own ``s`` column is not used, and each move's parameter in ``summary.json`` is
that spacing over its own waypoints. The moves become one spline through all their waypoints (:class:`ProgramPath`),
so the junctions are as smooth as any waypoint (q″ continuous) and one time law runs the
whole program: it passes each junction at the speed the limits allow there, never stopping
unless they make it. ``summary.json``'s ``program`` gives, for the final run, each junction's
ṡ in the program's s and in each move's own parameter (the boundary velocities that chain the
two moves) and the joint velocities there.
"""

from __future__ import annotations

import os
import re

import numpy as np

from topto.core.errors import PathError, parse_toml, read_text
from topto.paths.joint_file import check_within_limits, joint_path
from topto.paths.spline import SplinePath

__all__ = ["ProgramPath", "program_path", "program_files", "junction_records", "JOIN_TOLERANCE"]

#: Largest gap between one move's last waypoint and the next one's first [rad].
JOIN_TOLERANCE = 1e-6
#: Waypoint files a program folder runs.
WAYPOINT_SUFFIXES = (".csv", ".json")


class ProgramPath(SplinePath):
    """One spline through every move's waypoints (:func:`program_path`).

    Attributes:
        parts: The moves' file names, in order.
        bounds: The program's s where each move starts, and 1, shape ``(len(parts) + 1,)`` [-].
    """

    parts: tuple[str, ...] = ()
    bounds: np.ndarray = np.zeros(0)

    @property
    def junctions(self) -> np.ndarray:
        """The program's s at each junction between two moves, shape ``(len(parts) − 1,)`` [-]."""
        return self.bounds[1:-1]

    def describe(self) -> dict:
        return {**super().describe(), "program": {"parts": list(self.parts), "starts": self.bounds[:-1].tolist()}}


def program_files(source: str) -> list[str]:
    """The waypoint files of a program folder or ``.toml`` file, in run order (absolute paths)."""
    label = os.path.basename(os.path.normpath(source)) or source
    if os.path.isdir(source):
        files = sorted((f for f in os.listdir(source) if f.lower().endswith(WAYPOINT_SUFFIXES)
                        and os.path.isfile(os.path.join(source, f))), key=_natural)
        found = [os.path.join(source, f) for f in files]
    else:
        data = parse_toml(read_text(source, "program file", PathError), source)
        unknown = sorted(set(data) - {"paths"})
        if unknown:
            raise PathError(f"{label}: unknown key '{unknown[0]}' (a program file has one: paths)")
        listed = data.get("paths")
        if not isinstance(listed, list) or not all(isinstance(p, str) and p.strip() for p in listed):
            raise PathError(f"{label}: 'paths' must be a list of waypoint file names")
        found = [os.path.join(os.path.dirname(os.path.abspath(source)), p) for p in listed]
    if len(found) < 2:
        raise PathError(f"{label}: a program needs at least 2 waypoint files (.csv, .json), found {len(found)}")
    return [os.path.abspath(f) for f in found]


def _natural(name: str) -> list:
    """Sort key of a file name with its numbers read as numbers (``2_b.csv`` before ``10_a.csv``)."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def program_path(robot, file: str | None = None, degree: int = 5) -> ProgramPath:
    """The ``program`` path of ``robot``: every move of ``file`` (a folder or a ``.toml``) in order.

    Raises:
        PathError: a move's file is missing or malformed (as for the ``joint`` path), two moves do
            not join, or the spline through them leaves the joint limits.
    """
    if not file:
        raise PathError("path 'program' needs a folder of waypoint files or a .toml listing them: --path DIR")
    files = program_files(file)
    moves = [joint_path(robot, f, degree) for f in files]
    names = [os.path.basename(f) for f in files]
    waypoints = [move.knots_q for move in moves]
    for k in range(1, len(moves)):
        gap = np.abs(waypoints[k][0] - waypoints[k - 1][-1])
        if gap.max() > JOIN_TOLERANCE:
            j = int(np.argmax(gap))
            raise PathError(f"{names[k]} starts {gap[j]:.4g} rad from where {names[k - 1]} ends "
                            f"(joint {robot.joint_names[j]}): each move of a program starts at the last "
                            f"waypoint of the one before it")
    q = np.vstack([waypoints[0], *(w[1:] for w in waypoints[1:])])
    chord = np.linalg.norm(np.diff(q, axis=0), axis=1)
    if np.any(chord <= 0):
        k = int(np.argmax(chord <= 0))
        move = int(np.searchsorted(np.cumsum([w.shape[0] - 1 for w in waypoints]), k, side="right"))
        raise PathError(f"{names[min(move, len(names) - 1)]}: two waypoints in a row are identical (a program "
                        f"spaces its waypoints by their distance)")
    s = np.concatenate([[0.0], np.cumsum(chord)]) / chord.sum()
    starts = np.cumsum([0] + [w.shape[0] - 1 for w in waypoints])       # waypoint index of each move's start
    path = ProgramPath(s, q, robot.joint_names, name="program", degree=min(degree, 3) if q.shape[0] < 6 else degree)
    path.parts, path.bounds = tuple(names), s[starts]
    check_within_limits(path, robot, os.path.basename(os.path.normpath(file)))
    path.source = os.path.abspath(file)
    return path


def junction_records(path: ProgramPath, trajectory) -> list[dict]:
    """Each junction of ``path`` as ``trajectory`` passes it: the program's s and ṡ [1/s], ṡ of the
    move that ends and of the one that starts in their own parameters [1/s] (each move's s runs
    over [0, 1]), and the joint velocities [rad/s]."""
    records: list[dict] = []
    if path.junctions.size == 0:
        return records
    sd = trajectory.states_at(path.junctions)[0]
    dq = path.dq(path.junctions)
    width = np.diff(path.bounds)
    for k, (at, speed) in enumerate(zip(path.junctions, sd, strict=True)):
        records.append({"after": path.parts[k], "before": path.parts[k + 1], "s": float(at), "sd": float(speed),
                        "sd_end_of_move": float(speed / width[k]), "sd_start_of_next": float(speed / width[k + 1]),
                        "qd": (dq[k] * speed).tolist()})
    return records
