"""The options of ``topto plan``, each defined once.

Every field of :class:`PlanConfig` carries an :class:`Option` in its metadata: the kind
of value, its range and unit, the help text, the CLI flag when it is not the field's
name, and the old names still accepted. Everything else is derived from it:

- the TOML keys of ``--config`` and their checks (:func:`topto.app.config.load_config`);
- the kinds of value ``plan.json`` may hold (:func:`topto.app.config.check_plan_fields`);
- the checks of every value before any work (:func:`check_config`, called by ``preflight``);
- the options of ``topto plan``, with their help and ``[default: …]`` (:mod:`topto.app.cli`).

To add an option: add a field here with ``option(...)``; the file, the command line and
``plan.json`` know it at once (``tests/test_options.py`` checks that they do).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import InitVar, dataclass, field
from typing import Any

from topto.core.checks import check_number, describe_range, parse_number
from topto.core.errors import ConfigError

__all__ = ["Option", "PlanConfig", "OPTIONS", "ALIASES", "KINDS", "option", "check_config", "canonical_fields",
           "from_cli", "parse_floats", "parse_options", "DEFAULT_MISMATCH", "DEFAULT_MAX_INTERACTIONS",
           "MIN_CONTROL_PERIOD", "MAX_CONTROL_PERIOD", "ON_TRIP", "DEFAULT_UPDATE",
           "default", "shown_default", "flag", "help_text", "value_kinds", "accepts"]

#: Mismatch profile given to plants that take one when --mismatch is not set.
DEFAULT_MISMATCH = "default"
#: Default cap on plant runs (the paper needed 55 on the line).
DEFAULT_MAX_INTERACTIONS = 300
#: Accepted control periods [s]: 10 µs (fast drives) to 100 ms.
MIN_CONTROL_PERIOD, MAX_CONTROL_PERIOD = 1e-5, 0.1
#: What a run cut off at the torque ceiling does: end the loop, or mark the states it reached.
ON_TRIP = ("stop", "mark")
#: The update of step 2 unless one is given (fewest runs on the benchmarks).
DEFAULT_UPDATE = "torque-map"


@dataclass(frozen=True)
class Kind:
    """A kind of option value: what a ``PlanConfig``, a TOML file and the command line hold.

    Attributes:
        values: Kinds of value (keys of ``_ACCEPTS``) a field and ``plan.json`` may hold.
        toml: Kinds of value a TOML file may give (``values`` if empty).
        metavar: What the command line takes, for ``--help`` (None: Typer's own).
    """

    values: tuple[str, ...]
    toml: tuple[str, ...] = ()
    metavar: str | None = None


#: The kinds of option value.
KINDS = {
    "name": Kind(("a name",), metavar="NAME"),
    "integer": Kind(("an integer",)),
    "number": Kind(("a number",)),
    "choice": Kind(("a name",), metavar="NAME"),
    # A TOML grid is "NxM" or [N, M]; parse_grid says what is wrong with either.
    "grid": Kind(("two integers",), toml=("a name", "a list"), metavar="NxM"),
    "numbers": Kind(("a list of numbers",), metavar="V1,V2,…"),
    "names": Kind(("a list of names",), metavar="A,B,…"),
    "table": Kind(("a table",), metavar="KEY=VALUE"),
    "profile": Kind(("a name", "a profile"), toml=("a name",), metavar="NAME|FILE"),
}


@dataclass(frozen=True)
class Option:
    """How one ``PlanConfig`` field is given, checked and shown.

    Attributes:
        help: One sentence for ``--help`` (without the default).
        kind: A key of :data:`KINDS`.
        lo, hi, lo_open, hi_open, odd: The range of a number (see :func:`topto.core.checks.check_number`).
        unit: Unit of the value, in brackets in ``--help`` (``s``, ``rad/s``).
        choices: The names a ``choice`` accepts.
        flag: The CLI flag when it is not ``--field-name`` (``--vel-limit``).
        aliases: Older names still accepted: as CLI flags, TOML keys and ``plan.json`` keys.
        label: The name value messages use (default: the field's name).
        shown: The default as ``--help`` shows it (default: the field's default; None and
            empty tables show none).
        table: The TOML table the key lives in (``limits``), if not at the top level.
        metavar: What ``--help`` shows the flag takes (default: the kind's).
    """

    help: str
    kind: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    odd: bool = False
    unit: str = ""
    choices: tuple[str, ...] = ()
    flag: str | None = None
    aliases: tuple[str, ...] = ()
    label: str | None = None
    shown: str | None = None
    table: str | None = None
    metavar: str | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown option kind {self.kind!r}")

    def range_text(self) -> str:
        """``an integer in [1, 100000]``: what a value must be."""
        integer = self.kind == "integer"
        return describe_range(self.lo, self.hi, integer=integer, lo_open=self.lo_open, hi_open=self.hi_open,
                              odd=self.odd, unit=self.unit)


def option(default: Any = None, **spec) -> Any:
    """A ``PlanConfig`` field with its :class:`Option` (``default`` a list or dict is copied per config)."""
    meta = {"option": Option(**spec)}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class PlanConfig:
    """Everything ``topto plan`` needs; every field is an option of ``topto plan``
    (``--help`` lists them, generated from the :class:`Option` of each field).

    Limits are per joint in SI units ([rad/s], [rad/s²], [N·m]); None takes the
    default (URDF velocities, the robot's default accelerations — the paper's
    for ``topto6`` — and its default torques or the URDF efforts).

    ``marking`` is the old name of ``update``: ``PlanConfig(marking="paper")`` and
    ``config.marking`` still work.
    """

    robot: str = option("topto6", kind="name", help="Robot name (topto6, iiwa, panda, …) or URDF file.")
    path: str = option("line", kind="name",
                       help="Path name (line, cosine, …) or a joint waypoint file (.csv/.json).")
    plant: str = option("pinocchio", kind="name",
                        help="Plant that executes the trajectory (pinocchio, mujoco, …).")
    #: ``topto-sarsa-plus`` (issue 8); the paper's own is ``topto-sarsa``.
    learner: str = option("topto-sarsa-plus", kind="name",
                          help="Learner (topto-sarsa-plus, topto-sarsa, sarsa, dp, …).")
    constraints: str = option("kinematic", kind="name", help="Constraint set of step 1 (kinematic, …).")
    grid: tuple[int, int] | None = option(None, kind="grid", shown="the paper's for the path, else 350x500",
                                          help="Phase grid NxM.")
    seed: int = option(0, kind="integer", lo=0, hi=2 ** 63, hi_open=True, help="Seed of every random stream.")
    episodes: int | None = option(None, kind="integer", lo=1, shown="200000",
                                  help="Episode cap of the learner, per learning call.")
    velocity: list[float] | None = option(None, kind="numbers", unit="rad/s", flag="--vel-limit", table="limits",
                                          shown="URDF", help="Joint velocity limits, comma-separated.")
    acceleration: list[float] | None = option(None, kind="numbers", unit="rad/s²", flag="--acc-limit",
                                              table="limits", shown="the robot's; the paper's for topto6",
                                              help="Joint acceleration limits, comma-separated.")
    torque: list[float] | None = option(None, kind="numbers", unit="N·m", flag="--torque-limit", table="limits",
                                        shown="the robot's, else URDF", help="Torque limits, comma-separated.")
    jerk: list[float] | None = option(None, kind="numbers", unit="rad/s³", flag="--jerk-limit", table="limits",
                                      shown="none",
                                      help="Joint jerk limits, comma-separated: every trajectory run is kept within "
                                           "them at every control sample.")
    start_velocity: float = option(0.0, kind="number", lo=0.0, hi=1e6, unit="1/s", label="start velocity",
                                   shown="0: at rest",
                                   help="Path velocity ṡ at s = 0 (s runs over [0, 1]): the trajectory starts moving, "
                                        "as a move handed over at speed by the one before it.")
    end_velocity: float = option(0.0, kind="number", lo=0.0, hi=1e6, unit="1/s", label="end velocity",
                                 shown="0: at rest",
                                 help="Path velocity ṡ at s = 1: the trajectory ends moving, handed over at speed.")
    control_period: float = option(1e-3, kind="number", lo=MIN_CONTROL_PERIOD, hi=MAX_CONTROL_PERIOD, unit="s",
                                   label="control period", help="Control period.")
    learner_options: dict = option({}, kind="table", flag="--learner-opt",
                                   help="Learner parameter KEY=VALUE (e.g. alpha=0.8).")
    plant_options: dict = option({}, kind="table", flag="--plant-opt",
                                 help="Plant option KEY=VALUE (e.g. tracking=ideal).")
    out: str | None = option(None, kind="name", metavar="DIR", shown="runs/plan-<time>", help="Run directory.")
    #: Mismatch profile (name or TOML file) for plants that take one; None: ``default``.
    mismatch: str | None = option(None, kind="profile", shown=DEFAULT_MISMATCH,
                                  help="Mismatch profile of a simulated plant (default, mild, friction, payload, none) "
                                       "or a TOML file.")
    #: Most runs on the plant, the step-1 run included (1: step 1 only).
    max_interactions: int = option(DEFAULT_MAX_INTERACTIONS, kind="integer", lo=1, hi=100_000,
                                   label="max interactions",
                                   help="Most runs on the plant, the step-1 run included (1: step 1 only).")
    #: The update of step 2 (``transition``: fewest runs on the benchmarks; the paper's is ``paper``).
    update: str = option(DEFAULT_UPDATE, kind="name", aliases=("marking",),
                         help="Update of step 2 after a run (torque-map, transition, paper, column, scaled).")
    update_options: dict = option({}, kind="table", flag="--update-opt",
                                  help="Option of the step-2 update KEY=VALUE (e.g. prior=nominal).")
    #: Model-based planners (``toppra``, ``dp-torque``) planned on the nominal model and run
    #: on the plant after the loop, for comparison.
    baselines: list = option([], kind="names", flag="--baseline", shown="none",
                             help="Model-based planners to compare, run on the plant after the loop: ni, toppra, "
                                  "copp, copp-jerk, dp-torque, oracle, oracle-verified, oracle-grid (comma-separated).")
    #: Runs of the final trajectory after its first clean one that must be clean too.
    verify: int = option(0, kind="integer", lo=0, hi=1000,
                         help="Run a clean trajectory K more times; the loop ends only when all are clean.")
    #: A measured sample is over when it passes (1 − torque_margin) × the limit.
    torque_margin: float = option(0.0, kind="number", lo=0.0, hi=0.5, hi_open=True, label="torque margin",
                                  help="A sample is over when it passes (1 − margin) × the limit.")
    #: Odd window of the running median of |τ| before comparing (1: none).
    torque_filter: int = option(1, kind="integer", lo=1, hi=101, odd=True, label="torque filter", shown="1: none",
                                help="Odd window of a running median of |τ| before comparing with the limit.")
    #: The hard torque ceiling of every plant, × the torque limit: a run passing it is cut off.
    torque_trip: float = option(3.0, kind="number", lo=1.0, hi=100.0, unit="× the torque limit",
                                label="torque trip",
                                help="Hard torque ceiling of the plant, as a multiple of the torque limit, "
                                     "at which a run is cut off.")
    #: What a run cut off at the ceiling does: ``stop`` the loop, or ``mark`` the states reached and go on.
    on_trip: str = option("stop", kind="choice", choices=ON_TRIP, label="on trip",
                          help="At a cut-off: stop the loop, or mark the states reached and go on.")
    #: The old name of ``update`` (a keyword of the constructor only; not a field).
    marking: InitVar[str | None] = None

    def __post_init__(self, marking):
        # ``update`` left at its default does not conflict with ``marking``: that is the old call.
        if marking is not None:
            if marking != self.update and self.update != DEFAULT_UPDATE:
                raise ConfigError(f"'marking' is the old name of 'update': give one of them, "
                                  f"got marking = {marking!r} and update = {self.update!r}")
            self.update = marking


def _marking(self) -> str:
    """The old name of :attr:`PlanConfig.update`."""
    return self.update


def _set_marking(self, value) -> None:
    self.update = value


# After @dataclass, so that ``marking`` stays a constructor keyword and not a field.
PlanConfig.marking = property(_marking, _set_marking)

#: Field name → its Option, in field order.
OPTIONS: dict[str, Option] = {f.name: f.metadata["option"] for f in dataclasses.fields(PlanConfig)}
#: Old name → field name.
ALIASES: dict[str, str] = {alias: name for name, spec in OPTIONS.items() for alias in spec.aliases}


def default(name: str):
    """The default of field ``name``."""
    f = PlanConfig.__dataclass_fields__[name]
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def shown_default(name: str) -> str | None:
    """The default of field ``name`` as ``--help`` shows it (None: shows none)."""
    spec, value = OPTIONS[name], default(name)
    if spec.shown is not None:
        return spec.shown
    if value is None or value == {}:
        return None
    return f"{value:g}" if isinstance(value, float) else str(value)


def help_text(name: str) -> str:
    """``--help`` of field ``name``: its help, its range or unit, its default."""
    spec = OPTIONS[name]
    text = spec.help
    if spec.kind in ("integer", "number"):
        text += f" {spec.range_text()[0].upper()}{spec.range_text()[1:]}."
    elif spec.unit:
        text += f" In {spec.unit}."
    if spec.choices:
        text += f" One of {', '.join(spec.choices)}."
    if spec.aliases:
        text += f" ({', '.join('--' + a.replace('_', '-') for a in spec.aliases)}: its old name.)"
    shown = shown_default(name)
    return f"{text}  [default: {shown}]" if shown is not None else text


def flag(name: str) -> str:
    """The CLI flag of field ``name`` (``--vel-limit``, ``--seed``)."""
    return OPTIONS[name].flag or "--" + name.replace("_", "-")


def canonical_fields(fields: dict, where: str = "") -> dict:
    """``fields`` with old names (``marking``) given their field's name (``update``).

    Raises:
        ConfigError: an option given under both names, with different values.
    """
    out = dict(fields)
    for alias, name in ALIASES.items():
        if alias in out:
            value = out.pop(alias)
            if name in out and out[name] != value:
                prefix = f"{where}: " if where else ""
                raise ConfigError(f"{prefix}'{alias}' is the old name of '{name}': give one of them, "
                                  f"got {alias} = {shown_value(value)} and {name} = {shown_value(out[name])}")
            out[name] = value
    return out


# Values ---------------------------------------------------------------------------------
def _number(value) -> bool:      # a JSON or TOML number (NaN and ±inf are the checks' to refuse)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _profile(value) -> bool:
    from topto.plants.mismatch import MismatchProfile  # recorded as a table, or already read back

    return isinstance(value, (dict, MismatchProfile))


#: What each kind of value accepts (JSON and TOML types; a profile also as read back).
_ACCEPTS = {
    "null": lambda v: v is None,
    "a name": lambda v: isinstance(v, str),
    "an integer": _integer,
    "a number": _number,
    "a list": lambda v: isinstance(v, list),
    "two integers": lambda v: isinstance(v, (list, tuple)) and len(v) == 2 and all(map(_integer, v)),
    "a list of numbers": lambda v: isinstance(v, (list, tuple)) and all(map(_number, v)),
    "a list of names": lambda v: isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v),
    "a table": lambda v: isinstance(v, dict) and all(isinstance(k, str) for k in v),
    "a profile": _profile,
}


def value_kinds(name: str, *, toml: bool = False) -> tuple[str, ...]:
    """The kinds of value field ``name`` may hold (``plan.json``), or a TOML file may give."""
    kind = KINDS[OPTIONS[name].kind]
    kinds = (kind.toml or kind.values) if toml else kind.values
    return kinds if toml or default(name) is not None else (*kinds, "null")


def accepts(kinds: tuple[str, ...], value) -> bool:
    """True when ``value`` is one of ``kinds`` (names of :func:`value_kinds`)."""
    return any(_ACCEPTS[k](value) for k in kinds)


def shown_value(value) -> str:
    shown = repr(value)
    return shown if len(shown) <= 40 else shown[:37] + "..."


def check_config(config: PlanConfig) -> None:
    """Check every value of ``config`` (kinds, ranges, the grid's size, known baselines) before any work.

    Names (robot, learner, update, …) are resolved by ``preflight`` against the registry.

    Raises:
        ConfigError: one line naming the option and the bad value.
    """
    from topto.core.problem import check_grid_fits, parse_grid

    for name, spec in OPTIONS.items():
        value = getattr(config, name)
        label = spec.label or name
        if value is None and default(name) is None:
            continue
        if spec.kind in ("integer", "number"):
            check_number(value, label, spec.lo, spec.hi, integer=spec.kind == "integer", lo_open=spec.lo_open,
                         hi_open=spec.hi_open, odd=spec.odd, unit=spec.unit)
        elif spec.kind == "grid":
            if not accepts(("two integers",), value):
                raise ConfigError(f"grid must be two integers N x M, got {value!r}")
            parse_grid(f"{value[0]}x{value[1]}")      # the same sizes as --grid accepts
            check_grid_fits(*value)
        elif spec.kind == "choice":
            if value not in spec.choices:
                raise ConfigError(f"{label} must be {' or '.join(spec.choices)}, got {shown_value(value)}")
        elif not accepts(value_kinds(name), value):
            raise ConfigError(f"{label} must be {' or '.join(value_kinds(name))}, got {shown_value(value)}")
    # Heavy (numba kernels): imported when a configuration is checked, not when the CLI starts.
    from topto.baselines import BASELINES

    unknown = [str(b) for b in config.baselines if b not in BASELINES]
    if unknown:
        raise ConfigError(f"unknown baseline {', '.join(unknown)} (known: {', '.join(BASELINES)})")
    if config.start_velocity > 0.0 or config.end_velocity > 0.0:
        # What a law with moving ends cannot be: each is planned from rest to rest.
        given = "--start-velocity/--end-velocity"
        if config.jerk is not None:
            raise ConfigError(f"{given} with --jerk-limit: a jerk-limited law starts and ends at rest; to chain "
                              f"moves within jerk limits plan them as one program (--path FOLDER)")
        if config.baselines:
            raise ConfigError(f"{given} with --baseline: the baselines plan from rest to rest; drop --baseline")


# The command line -------------------------------------------------------------------------
def parse_floats(text: str | None, what: str) -> list[float] | None:
    """``"50,42,70"`` → ``[50.0, 42.0, 70.0]`` (None stays None)."""
    if text is None:
        return None
    try:
        return [parse_number(v) for v in text.replace(";", ",").split(",")]
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated numbers, got '{text}'") from None


def parse_options(items: list[str], what: str) -> dict:
    """``["alpha=0.5", "name=x"]`` → ``{"alpha": 0.5, "name": "x"}`` (values as JSON when they parse)."""
    opts = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{what} option '{item}' is not KEY=VALUE")
        try:
            opts[key.strip().replace("-", "_")] = json.loads(value)
        except json.JSONDecodeError:
            opts[key.strip().replace("-", "_")] = value
    return opts


def from_cli(name: str, value):
    """The value of field ``name`` from what its CLI option gave (text, a number, repeated KEY=VALUE)."""
    kind = OPTIONS[name].kind
    if kind == "grid":
        from topto.core.problem import parse_grid

        return parse_grid(value)
    if kind == "numbers":
        return parse_floats(value, flag(name))
    if kind == "names":
        return [v.strip() for v in value.split(",") if v.strip()]
    if kind == "table":
        return parse_options(value, flag(name))
    return value
