"""``joint``: a spline through joint waypoints read from a CSV or JSON file.

CSV: one row per waypoint, joint positions in [rad]. An optional header names
the columns; a column named ``s`` gives the path parameter of each row.
Without ``s``, waypoints are spaced by their joint-space chord length.

JSON: ``{"joint_names": [...], "s": [...], "q": [[...], ...]}`` (``joint_names``
and ``s`` optional) or a bare list of rows.

Named columns are matched to the robot's joints by name (any order); unnamed
ones must be in the robot's joint order.
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np

from topto.core.checks import has_bool, parse_number
from topto.core.errors import PathError, read_text
from topto.paths.spline import SplinePath

__all__ = ["joint_path", "read_waypoints"]


def read_waypoints(file: str) -> tuple[list[str] | None, np.ndarray | None, np.ndarray]:
    """Read ``(joint_names or None, s or None, q (K, dof))`` from a CSV or JSON file."""
    text = read_text(file, "path file", PathError)
    if file.lower().endswith(".json"):
        return _parse_json(text, file)
    return _parse_csv(text, file)


def _parse_json(text: str, file: str):
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PathError(f"{file}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise PathError(f"{file}: malformed JSON (nested too deeply)") from None
    names, s = None, None
    if isinstance(data, dict):
        if "q" not in data:
            raise PathError(f"{file}: JSON path needs a 'q' list of waypoints")
        names, s, rows = data.get("joint_names"), data.get("s"), data["q"]
    else:
        rows = data
    try:
        if has_bool(rows) or has_bool(s):
            raise TypeError("true/false is not a number")
        q = np.array(rows, dtype=float)
        s = None if s is None else np.array(s, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise PathError(f"{file}: waypoints must be lists of numbers of equal length") from None
    if names is not None and (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
        raise PathError(f"{file}: 'joint_names' must be a list of strings")
    if q.ndim != 2 or q.shape[0] == 0 or q.shape[1] == 0:
        raise PathError(f"{file}: 'q' must be a list of waypoints, each a list of joint positions")
    if not np.all(np.isfinite(q)):
        raise PathError(f"{file}: waypoints must be finite numbers")
    if s is not None and s.ndim != 1:
        raise PathError(f"{file}: 's' must be a list of numbers")
    return names, s, q


def _parse_csv(text: str, file: str):
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    if not rows:
        raise PathError(f"{file}: the file holds no waypoints")
    header = None
    try:
        [parse_number(c) for c in rows[0]]
    except ValueError:
        header = [c.strip() for c in rows[0]]
        rows = rows[1:]
    width = len(header) if header else len(rows[0]) if rows else 0
    values = []
    for k, row in enumerate(rows, start=2 if header else 1):
        if len(row) != width:
            raise PathError(f"{file}: line {k} has {len(row)} values, expected {width}")
        try:
            values.append([parse_number(c) for c in row])
        except ValueError:
            raise PathError(f"{file}: line {k} has a value that is not a number") from None
        if not all(np.isfinite(values[-1])):      # as the JSON reader: finite numbers only
            raise PathError(f"{file}: line {k} has a NaN or infinite value")
    q = np.array(values, dtype=float).reshape(len(values), width)
    s = None
    if header and "s" in header:
        k = header.index("s")
        s = q[:, k]
        q = np.delete(q, k, axis=1)
        header = header[:k] + header[k + 1:]
    return header, s, q


def joint_path(robot, file: str | None = None, degree: int = 5) -> SplinePath:
    """The ``joint`` path of ``robot`` through the waypoints in ``file``.

    Raises:
        PathError: missing or malformed file, NaN, fewer than 2 waypoints,
            non-monotone s, repeated waypoints, wrong number of joints, or a
            waypoint outside the joint limits.
    """
    if not file:
        raise PathError("path 'joint' needs a waypoint file: --path FILE.csv (or .json)")
    names, s, q = read_waypoints(file)
    label = os.path.basename(file)
    if q.ndim != 2:
        raise PathError(f"{label}: waypoints must be rows of joint positions (a list of lists)")
    if q.shape[0] < 2:
        raise PathError(f"{label}: need at least 2 waypoints, got {q.shape[0]}")
    if names is not None and len(names) != q.shape[1]:
        raise PathError(f"{label}: {len(names)} joint names for waypoints of {q.shape[1]} values")
    if not np.all(np.isfinite(q)) or (s is not None and not np.all(np.isfinite(s))):
        raise PathError(f"{label}: waypoints contain NaN or infinite values")
    if names:
        missing = [n for n in robot.joint_names if n not in names]
        if missing or len(names) != len(set(names)):
            # The header itself is not quoted: a file given by mistake (a link to a system file)
            # would have its first line printed. Only the robot's own joint names are.
            repeated = sorted({n for n in names if names.count(n) > 1 and n in robot.joint_names})
            raise PathError(f"{label}: the header's {len(names)} columns do not name the robot's joints "
                            f"{list(robot.joint_names)} (missing: {', '.join(missing) or 'none'}; "
                            f"repeated: {', '.join(repeated) or 'none'})")
        if len(names) != robot.dof:
            raise PathError(f"{label}: {len(names)} joint columns, robot {robot.name} has {robot.dof} joints")
        q = q[:, [names.index(n) for n in robot.joint_names]]
    if q.shape[1] != robot.dof:
        raise PathError(f"{label}: waypoints have {q.shape[1]} joints, robot {robot.name} has {robot.dof}")
    bad = (q < robot.position_lower - 1e-9) | (q > robot.position_upper + 1e-9)
    if np.any(bad):
        k, j = np.argwhere(bad)[0]
        raise PathError(f"{label}: waypoint {k + 1} puts joint {robot.joint_names[j]} at "
                        f"{q[k, j]:.4g} rad, outside its limits "
                        f"[{robot.position_lower[j]:.4f}, {robot.position_upper[j]:.4f}]")
    if s is None:
        with np.errstate(all="ignore"):     # huge values overflow to inf: refused below, no warning
            chord = np.linalg.norm(np.diff(q, axis=0), axis=1)
        if np.any(chord <= 0):
            k = int(np.argmax(chord <= 0))
            raise PathError(f"{label}: waypoints {k + 1} and {k + 2} are identical")
        s = np.concatenate([[0.0], np.cumsum(chord)])
    if s.shape != (q.shape[0],):
        raise PathError(f"{label}: {s.size} values of s for {q.shape[0]} waypoints")
    with np.errstate(all="ignore"):
        steps = np.diff(s)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise PathError(f"{label}: s must increase strictly (row {k + 2}: {s[k + 1]:g} after {s[k]:g})")
    with np.errstate(all="ignore"):
        s = (s - s[0]) / (s[-1] - s[0])
    if not np.all(np.isfinite(s)):
        raise PathError(f"{label}: the s values span more than floating point can hold")
    path = SplinePath(s, q, robot.joint_names, name="joint", degree=min(degree, 3) if q.shape[0] < 6 else degree)
    check_within_limits(path, robot, label)
    path.source = os.path.abspath(file)
    return path


def check_within_limits(path: SplinePath, robot, label: str) -> None:
    """Refuse a spline that leaves the joint position limits between its knots (overshoot)."""
    s = np.linspace(0.0, 1.0, max(4001, 50 * path.knots_s.size))
    q = path.q(s)
    bad = (q < robot.position_lower) | (q > robot.position_upper)
    if np.any(bad):
        k, j = np.argwhere(bad)[0]
        raise PathError(f"{label}: the spline through the waypoints puts joint {robot.joint_names[j]} at "
                        f"{q[k, j]:.4f} rad at s={s[k]:.4f}, outside its limits "
                        f"[{robot.position_lower[j]:.4f}, {robot.position_upper[j]:.4f}] (overshoot "
                        f"between waypoints: add waypoints or move them away from the limit)")
