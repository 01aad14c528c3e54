"""``topto plan --config FILE.toml``: a plan's options kept in a file.

Keys are the options of :class:`~topto.app.options.PlanConfig` (``topto plan``'s long
option names, ``-`` or ``_``), with limits and plugin options as tables; the keys and
their kinds are derived from :mod:`topto.app.options`::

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
    update = "torque-map"       # or transition, paper (old name: marking)

    [limits]                    # per joint, SI units
    acceleration = [50, 42, 70, 80, 80, 80]
    torque = [104, 103, 35, 8, 6.5, 6.5]

    [learner_options]
    epsilon = 0.3

    [plant_options]
    tracking = "ideal"

    [update_options]
    prior = "nominal"

Options given on the command line override the file. A file named in it (``path``,
``robot``, ``mismatch``) is found from the TOML file's own folder when relative, as in a
sweep file, so that a cell's folder of files works from wherever topto is started.
"""

from __future__ import annotations

import os

from topto.app.options import OPTIONS, accepts, canonical_fields, value_kinds
from topto.core.errors import ConfigError, parse_toml, read_text

__all__ = ["load_config", "check_plan_fields", "names_a_file", "CONFIG_KEYS", "TABLES", "PLAN_FIELDS",
           "FILE_KEYS"]

#: Options whose value may be a file rather than a name (a waypoint file, a URDF, a profile).
FILE_KEYS = ("path", "robot", "mismatch")

#: TOML tables holding options (``[limits]``) → the options in them.
TABLES = {table: [name for name, spec in OPTIONS.items() if spec.table == table]
          for table in dict.fromkeys(spec.table for spec in OPTIONS.values() if spec.table)}
#: Top-level TOML keys (options and old names) → the kinds of value they take.
CONFIG_KEYS = {name: value_kinds(name, toml=True) for name, spec in OPTIONS.items() if not spec.table}
CONFIG_KEYS.update({alias: CONFIG_KEYS[name] for name in CONFIG_KEYS for alias in OPTIONS[name].aliases})
#: The kinds of value each ``PlanConfig`` field may hold in ``plan.json`` (checked by ``plan()``).
PLAN_FIELDS = {name: value_kinds(name) for name in OPTIONS}


def load_config(file: str) -> dict:
    """Read and check a TOML plan file; returns keyword arguments of ``PlanConfig``.

    Raises:
        ConfigError: unreadable or malformed file, unknown key, wrong type.
    """
    from topto.core.problem import parse_grid

    text = read_text(file, "config file", ConfigError)
    data = parse_toml(text, file)
    out: dict = {}
    spelled: dict = {}
    for raw_key, value in data.items():
        key = raw_key.replace("-", "_")
        if key in spelled:          # max-interactions and max_interactions: one option, given twice
            raise ConfigError(f"{file}: '{spelled[key]}' and '{raw_key}' are the same option: give it once")
        spelled[key] = raw_key
        if key in TABLES:
            if not isinstance(value, dict):
                raise ConfigError(f"{file}: '{raw_key}' must be a table ([{raw_key}])")
            allowed = TABLES[key]
            for name, vec in value.items():
                if name not in allowed:
                    raise ConfigError(f"{file}: unknown limit '{name}' ({key}: {', '.join(allowed)})")
                if not accepts(value_kinds(name, toml=True), vec) or not isinstance(vec, list):
                    raise ConfigError(f"{file}: {key}.{name} must be a list of numbers")
                out[name] = [float(v) for v in vec]
            continue
        if key not in CONFIG_KEYS:
            known = ", ".join(sorted([*CONFIG_KEYS, *TABLES]))
            raise ConfigError(f"{file}: unknown key '{raw_key}' (keys: {known})")
        kinds = CONFIG_KEYS[key]
        if kinds == ("a table",):
            if not isinstance(value, dict):
                raise ConfigError(f"{file}: '{raw_key}' must be a table ([{raw_key}])")
            table = {}
            for k, v in value.items():
                if k.replace("-", "_") in table:
                    raise ConfigError(f"{file}: [{raw_key}] gives '{k}' twice (- and _ spell the same key)")
                table[k.replace("-", "_")] = v
            value = table
        elif not accepts(kinds, value):
            raise ConfigError(f"{file}: '{raw_key}' has the wrong type ({type(value).__name__}; "
                              f"it takes {' or '.join(kinds)})")
        if key == "grid":
            value = parse_grid(value if isinstance(value, str) else "x".join(str(v) for v in value))
        out[key] = value
    out = canonical_fields(out, file)
    base = os.path.dirname(os.path.abspath(file))
    for key in FILE_KEYS:
        value = out.get(key)
        if names_a_file(value) and not os.path.isabs(value):
            out[key] = os.path.join(base, value)
    return out


def names_a_file(value) -> bool:
    """Whether an option's value is a file (it has a folder in it or a file's extension), not a name."""
    return isinstance(value, str) and (os.sep in value or value.lower().endswith((".csv", ".json", ".urdf", ".toml")))


def check_plan_fields(fields: dict, where: str) -> None:
    """Refuse ``PlanConfig`` keyword arguments of the wrong kind, in one line.

    For a configuration read from a file topto wrote (``plan.json``, ``--resume``) that
    may have been edited by hand: a field of the wrong JSON type would otherwise fail
    deep inside ``plan()``. Old names (``marking``) are checked as their field; unknown
    fields are left to the caller.

    Raises:
        ConfigError: ``where: 'field' must be …, got …``.
    """
    for key, value in canonical_fields(fields, where).items():
        kinds = PLAN_FIELDS.get(key)
        if kinds is not None and not accepts(kinds, value):
            shown = repr(value)
            shown = shown if len(shown) <= 40 else shown[:37] + "..."
            raise ConfigError(f"{where}: '{key}' must be {' or '.join(kinds)}, got {shown}")
