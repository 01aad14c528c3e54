"""``topto plan --config FILE.toml``: a plan's options kept in a file.

Keys are the long option names of ``topto plan`` (``-`` or ``_``), with limits
and plugin options as tables::

    robot = "topto6"
    path = "cosine"             # or a waypoint file: "cell/pick.csv"
    learner = "topto-sarsa-plus"
    grid = "550x500"            # or [550, 500]
    seed = 3
    episodes = 300000
    control_period = 0.001      # [s]
    plant = "mujoco"
    mismatch = "default"        # or a profile file: "cell/arm-mismatch.toml"
    max_interactions = 300

    [limits]                    # per joint, SI units
    acceleration = [50, 42, 70, 80, 80, 80]
    torque = [104, 103, 35, 8, 6.5, 6.5]

    [learner_options]
    epsilon = 0.3

    [plant_options]
    tracking = "ideal"

Options given on the command line override the file.
"""

from __future__ import annotations

import tomllib

from topto.core.errors import ConfigError, read_text

__all__ = ["load_config", "check_plan_fields", "CONFIG_KEYS"]

#: Scalar keys and their expected types.
CONFIG_KEYS = {
    "robot": str, "path": str, "plant": str, "learner": str,
    "constraints": str, "grid": (str, list), "seed": int, "episodes": int,
    "control_period": (int, float), "out": str, "mismatch": str, "max_interactions": int,
    "marking": str, "baselines": list, "verify": int, "torque_margin": (int, float), "torque_filter": int,
}
TABLES = {"limits": ("velocity", "acceleration", "torque"), "learner_options": None,
          "plant_options": None}


def load_config(file: str) -> dict:
    """Read and check a TOML plan file; returns keyword arguments of ``PlanConfig``.

    Raises:
        ConfigError: unreadable or malformed file, unknown key, wrong type.
    """
    from topto.core.problem import parse_grid

    text = read_text(file, "config file", ConfigError)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{file}: malformed TOML: {exc}") from None
    out: dict = {}
    for raw_key, value in data.items():
        key = raw_key.replace("-", "_")
        if key in TABLES:
            if not isinstance(value, dict):
                raise ConfigError(f"{file}: '{raw_key}' must be a table ([{raw_key}])")
            allowed = TABLES[key]
            if key == "limits":
                for name, vec in value.items():
                    if name not in allowed:
                        raise ConfigError(f"{file}: unknown limit '{name}' (limits: {', '.join(allowed)})")
                    if not isinstance(vec, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                            for v in vec):
                        raise ConfigError(f"{file}: limits.{name} must be a list of numbers")
                    out[name] = [float(v) for v in vec]
            else:
                out[key] = {k.replace("-", "_"): v for k, v in value.items()}
            continue
        if key not in CONFIG_KEYS:
            known = ", ".join(sorted([*CONFIG_KEYS, *TABLES]))
            raise ConfigError(f"{file}: unknown key '{raw_key}' (keys: {known})")
        expected = CONFIG_KEYS[key]
        if isinstance(value, bool) or not isinstance(value, expected):
            raise ConfigError(f"{file}: '{raw_key}' has the wrong type ({type(value).__name__})")
        if key == "grid":
            value = parse_grid(value if isinstance(value, str) else "x".join(str(v) for v in value))
        out[key] = value
    return out



def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _profile(value) -> bool:
    from topto.plants.mismatch import MismatchProfile     # recorded as a table, or already read back

    return isinstance(value, (dict, MismatchProfile))


#: What each kind of value named in PLAN_FIELDS accepts.
_KINDS = {
    "null": lambda v: v is None,
    "a name": lambda v: isinstance(v, str),
    "an integer": _integer,
    "a number": _number,
    "two integers": lambda v: isinstance(v, (list, tuple)) and len(v) == 2 and all(map(_integer, v)),
    "a list of numbers": lambda v: isinstance(v, (list, tuple)) and all(map(_number, v)),
    "a list of names": lambda v: isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v),
    "a table": lambda v: isinstance(v, dict) and all(isinstance(k, str) for k in v),
    "a profile": _profile,
}
#: The kinds of value each ``PlanConfig`` field may hold (the values are checked by ``plan()``).
PLAN_FIELDS = {
    **dict.fromkeys(("robot", "path", "plant", "learner", "constraints", "marking"), ("a name",)),
    "out": ("a name", "null"), "mismatch": ("a name", "a profile", "null"),
    "grid": ("two integers", "null"), "episodes": ("an integer", "null"),
    **dict.fromkeys(("seed", "max_interactions", "verify", "torque_filter"), ("an integer",)),
    **dict.fromkeys(("control_period", "torque_margin"), ("a number",)),
    **dict.fromkeys(("velocity", "acceleration", "torque"), ("a list of numbers", "null")),
    **dict.fromkeys(("learner_options", "plant_options"), ("a table",)),
    "baselines": ("a list of names",),
}


def check_plan_fields(fields: dict, where: str) -> None:
    """Refuse ``PlanConfig`` keyword arguments of the wrong kind, in one line.

    For a configuration read from a file topto wrote (``plan.json``, ``--resume``) that
    may have been edited by hand: a field of the wrong JSON type would otherwise fail
    deep inside ``plan()``. Unknown fields are left to the caller.

    Raises:
        ConfigError: ``where: 'field' must be …, got …``.
    """
    for key, value in fields.items():
        kinds = PLAN_FIELDS.get(key)
        if kinds is not None and not any(_KINDS[kind](value) for kind in kinds):
            shown = repr(value)
            shown = shown if len(shown) <= 40 else shown[:37] + "..."
            raise ConfigError(f"{where}: '{key}' must be {' or '.join(kinds)}, got {shown}")
