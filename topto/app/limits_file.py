"""``topto plan --limits FILE``: joint limits from MoveIt's ``joint_limits.yaml`` or a TOML per joint.

Two formats, told apart by the file's extension:

- ``.yaml``/``.yml``: MoveIt's (and ros2_control's) ``joint_limits.yaml``::

      default_velocity_scaling_factor: 0.1        # read and ignored (a planning request's scaling)
      default_acceleration_scaling_factor: 0.1
      joint_limits:
        joint1:
          has_velocity_limits: true
          max_velocity: 2.0                       # [rad/s]
          has_acceleration_limits: false          # no limit from the file: the robot's own
          max_acceleration: 0
          has_effort_limits: true                 # ros2_control
          max_effort: 104                         # [N·m]

  A ``max_*`` counts only under ``has_*: true``, as MoveIt and ros2_control read it; jerk
  (``max_jerk`` [rad/s³]) is used like ``--jerk-limit``; deceleration, position and soft limits
  are read (checked where ``has_*`` is true) and not used: topto has no such limits yet.
- ``.toml``: one table per joint with any of ``velocity`` [rad/s], ``acceleration``
  [rad/s²], ``torque`` [N·m] and ``jerk`` [rad/s³]::

      [joint1]
      velocity = 2.0
      torque = 104

Every joint of the robot must be in the file, and every name in it must be a joint of the
robot (the joints a robot locks, such as Panda's fingers in its MoveIt file, are ignored).
A quantity the file gives for some joints only takes the base list (``--config``'s
``[limits]``) or else the robot's own limit for the others; a quantity it gives for no
joint is not returned (the robot's default; for jerk: none). Jerk, which has no default,
must be given for every joint or for none. Every fault is one ``ConfigError`` line.
"""

from __future__ import annotations

import os
import re

from topto.core.checks import check_number
from topto.core.errors import ConfigError, parse_toml, read_text

__all__ = ["QUANTITIES", "read_limits", "limits_for_robot", "resolve_limits_file"]

#: The limits topto uses, as ``PlanConfig`` fields, with their units.
QUANTITIES = {"velocity": "rad/s", "acceleration": "rad/s²", "torque": "N·m", "jerk": "rad/s³"}

#: MoveIt ``joint_limits.yaml``: ``has_*`` flag → (its ``max_*`` key, the topto quantity or None: not used, unit).
_YAML_LIMITS = {
    "has_velocity_limits": ("max_velocity", "velocity", "rad/s"),
    "has_acceleration_limits": ("max_acceleration", "acceleration", "rad/s²"),
    "has_effort_limits": ("max_effort", "torque", "N·m"),
    "has_jerk_limits": ("max_jerk", "jerk", "rad/s³"),
    "has_deceleration_limits": ("max_deceleration", None, "rad/s²"),
}
#: Other per-joint keys of ros2_control's ``joint_limits`` (position and soft limits): accepted, not used.
_YAML_UNUSED = ("has_position_limits", "min_position", "max_position", "angle_wraps", "has_soft_limits",
                "k_position", "k_velocity", "soft_lower_limit", "soft_upper_limit")
_YAML_KEYS = (*_YAML_LIMITS, *(v[0] for v in _YAML_LIMITS.values()), *_YAML_UNUSED)
#: Top-level keys of MoveIt's file besides ``joint_limits`` (the default scaling of a planning request).
_YAML_IGNORED_TOP = ("default_velocity_scaling_factor", "default_acceleration_scaling_factor")

#: TOML keys → the topto quantity (None: checked, not used) and the unit.
_TOML_KEYS = {"velocity": ("velocity", "rad/s"), "acceleration": ("acceleration", "rad/s²"),
              "torque": ("torque", "N·m"), "jerk": ("jerk", "rad/s³")}

# PyYAML reads YAML 1.1, where ``1e3`` (no dot) is a string; YAML 1.2 readers (ROS's yaml-cpp) read a number.
_EXPONENT = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _value(value, name: str, unit: str, file: str) -> float:
    if isinstance(value, str) and _EXPONENT.fullmatch(value.strip()):
        value = float(value)
    if isinstance(value, (list, dict)):     # not shown whole: an alias-built list may be huge
        kind = "list" if isinstance(value, list) else "mapping"
        raise ConfigError(f"{file}: {name} must be a number > 0 {unit}, got a {kind}")
    return check_number(value, name, lo=0.0, lo_open=True, unit=unit, where=f"{file}: ")


def _refuse_duplicates(node, file: str) -> None:
    """A key given twice in a mapping (PyYAML keeps the last one silently): a joint listed twice."""
    import yaml

    todo, visited = [node], set()
    while todo:
        node = todo.pop()
        if id(node) in visited:     # an alias is the node itself: each is walked once (no "billion laughs")
            continue
        visited.add(id(node))
        if isinstance(node, yaml.MappingNode):
            seen: set = set()
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode):
                    if key.value in seen:
                        raise ConfigError(f"{file}: '{key.value}' is given twice in one mapping "
                                          f"(again at line {key.start_mark.line + 1})")
                    seen.add(key.value)
                todo.append(value)
        elif isinstance(node, yaml.SequenceNode):
            todo.extend(node.value)


def _load_yaml(text: str, file: str) -> dict:
    try:
        import yaml
    except ImportError:     # a dependency of topto; missing only in a broken install
        raise ConfigError(f"{file}: reading YAML needs PyYAML (pip install PyYAML)") from None
    try:
        _refuse_duplicates(yaml.compose(text, Loader=yaml.SafeLoader), file)    # nodes only: nothing is built
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        problem, mark = getattr(exc, "problem", None), getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        if isinstance(exc, yaml.constructor.ConstructorError) and "for the tag" in str(problem):
            tag = str(problem).split("for the tag", 1)[1].strip()
            raise ConfigError(f"{file}: the tag {tag}{where} is not plain YAML data (limits are read with "
                              f"yaml.safe_load: no Python objects)") from None
        if problem:         # without PyYAML's '"<unicode string>"' and its excerpt of the source
            detail = ", ".join(str(p) for p in (getattr(exc, "context", None), problem) if p)
            detail += where
        else:
            detail = " ".join(str(exc).split())
        raise ConfigError(f"{file}: malformed YAML ({detail})") from None
    except RecursionError:
        raise ConfigError(f"{file}: malformed YAML (nested too deeply)") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{file}: not a MoveIt joint_limits.yaml (a mapping with 'joint_limits:' is expected, "
                          f"got {'an empty file' if data is None else type(data).__name__})")
    unknown = [str(k) for k in data if k != "joint_limits" and k not in _YAML_IGNORED_TOP]
    if unknown:
        shown = ", ".join(repr(k) for k in unknown[:5]) + (", …" if len(unknown) > 5 else "")
        raise ConfigError(f"{file}: unknown top-level key {shown} "
                          f"(MoveIt's joint_limits.yaml has joint_limits: with the joints under it, "
                          f"and {', '.join(_YAML_IGNORED_TOP)})")
    if "joint_limits" not in data:
        raise ConfigError(f"{file}: no 'joint_limits:' mapping (MoveIt's joint_limits.yaml puts the joints under it)")
    joints = data["joint_limits"]
    if not isinstance(joints, dict):
        raise ConfigError(f"{file}: 'joint_limits' must be a mapping of joint names")
    out: dict = {}
    for joint, entry in joints.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"{file}: joint_limits.{joint} must be a mapping (has_velocity_limits, max_velocity, …)")
        bad = [str(k) for k in entry if k not in _YAML_KEYS]
        if bad:
            raise ConfigError(f"{file}: joint_limits.{joint}: unknown key {', '.join(repr(k) for k in bad)} "
                              f"(keys: {', '.join(_YAML_KEYS)})")
        given: dict = {}
        for has, (key, quantity, unit) in _YAML_LIMITS.items():
            flag = entry.get(has, False)
            if not isinstance(flag, bool):
                shown = repr(flag) if isinstance(flag, (int, float, str)) else f"a {type(flag).__name__}"
                raise ConfigError(f"{file}: joint_limits.{joint}.{has} must be true or false, got {shown[:40]}")
            if not flag:
                if has not in entry and key in entry:
                    # MoveIt and ros2_control read max_* only under has_*: true; taking it here would differ.
                    raise ConfigError(f"{file}: joint_limits.{joint} gives {key} without {has}: true "
                                      f"(MoveIt ignores it then): add {has}: true, or drop {key}")
                continue
            if key not in entry:
                raise ConfigError(f"{file}: joint_limits.{joint}: {has}: true and no {key}")
            number = _value(entry[key], f"joint_limits.{joint}.{key}", unit, file)
            if quantity is not None:
                given[quantity] = number
        out[str(joint)] = given
    return out


def _load_toml(text: str, file: str) -> dict:
    data = parse_toml(text, file)
    out: dict = {}
    for joint, entry in data.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"{file}: '{joint}' must be a table of its limits ([{joint}] with "
                              f"{', '.join(_TOML_KEYS)})")
        given: dict = {}
        for key, value in entry.items():
            if key not in _TOML_KEYS:
                raise ConfigError(f"{file}: [{joint}] has unknown limit '{key}' (limits: {', '.join(_TOML_KEYS)})")
            quantity, unit = _TOML_KEYS[key]
            number = _value(value, f"{joint}.{key}", unit, file)
            if quantity is not None:
                given[quantity] = number
        out[joint] = given
    return out


def read_limits(file: str) -> dict[str, dict[str, float]]:
    """The limits a file gives: joint name → {quantity: value} (``velocity``, ``acceleration``,
    ``torque``, ``jerk``; the unused limits checked and dropped).

    Raises:
        ConfigError: unreadable or malformed file, unknown key, a value that is not a number > 0.
    """
    ext = os.path.splitext(file)[1].lower()
    if ext not in (".yaml", ".yml", ".toml"):
        raise ConfigError(f"limits file {file}: give MoveIt's joint_limits.yaml (.yaml, .yml) or a .toml")
    text = read_text(file, "limits file", ConfigError)
    return _load_toml(text, file) if ext == ".toml" else _load_yaml(text, file)


def limits_for_robot(file: str, robot, base: dict | None = None, skip=()) -> dict[str, list[float]]:
    """The per-joint lists, in ``robot.joint_names`` order, of each quantity ``file`` gives.

    Args:
        file: The limits file.
        robot: A loaded :class:`~topto.robots.robot.Robot`.
        base: Lists a joint the file leaves without a limit takes its value from (``--config``'s
            ``[limits]``: quantity → list); the robot's own limit where a quantity is not there.
        skip: Quantities not wanted (given on the command line, which wins).

    Raises:
        ConfigError: a joint of the robot missing, a name that is none of its joints, or any
            fault of :func:`read_limits`.
    """
    from topto.robots.limits import resolve_limits

    given = read_limits(file)
    names = list(robot.joint_names)
    locked = set(robot.spec.locked_joints) if robot.spec is not None else set()
    unknown = [j for j in given if j not in names and j not in locked]
    if unknown:
        raise ConfigError(f"{file}: {', '.join(unknown)} {'is not a joint' if len(unknown) == 1 else 'are not joints'}"
                          f" of robot {robot.name} (its joints: {', '.join(names)})")
    missing = [j for j in names if j not in given]
    if missing:
        raise ConfigError(f"{file}: no limits for {', '.join(missing)} (the robot's joints: {', '.join(names)})")
    base = base or {}
    out: dict[str, list[float]] = {}
    for quantity in QUANTITIES:
        if quantity in skip or not any(quantity in given[j] for j in names):
            continue
        if all(quantity in given[j] for j in names):
            out[quantity] = [given[j][quantity] for j in names]
            continue
        fallback = base.get(quantity)
        if fallback is None and quantity == "jerk":
            lacking = ", ".join(j for j in names if quantity not in given[j])
            raise ConfigError(f"{file}: jerk limits for some joints only (none for {lacking}), and jerk has no "
                              f"default: give every joint's, or --jerk-limit")
        if fallback is None:
            # Only this quantity's default is wanted: the others are given placeholders.
            others = {q: [1.0] * robot.dof for q in QUANTITIES if q != quantity}
            try:
                fallback = resolve_limits(robot, **others)[quantity].tolist()
            except ConfigError as exc:
                raise ConfigError(f"{file}: {quantity} limits for some joints only, and {exc}") from None
        elif len(fallback) != robot.dof:
            raise ConfigError(f"limits.{quantity} has {len(fallback)} values, robot {robot.name} has {robot.dof} "
                              f"joints")
        out[quantity] = [given[j][quantity] if quantity in given[j] else float(fallback[k])
                         for k, j in enumerate(names)]
    return out


def resolve_limits_file(file: str, fields: dict, skip=()) -> dict[str, list[float]]:
    """:func:`limits_for_robot` for the robot ``fields`` (``PlanConfig`` keyword arguments) names,
    loaded from the installed plugins' registry as ``plan()`` loads it."""
    from topto.app.options import default
    from topto.plugins import get_registry
    from topto.robots.robot import load_robot

    if not file.strip():
        raise ConfigError("--limits needs a file name")
    robot = load_robot(fields.get("robot", default("robot")), get_registry())
    return limits_for_robot(file, robot, base={q: fields.get(q) for q in QUANTITIES}, skip=skip)
