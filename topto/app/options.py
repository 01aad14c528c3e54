"""The options of ``topto plan`` (placeholder until the schema lands)."""

from __future__ import annotations

from dataclasses import dataclass, field

from topto.core.errors import ConfigError

__all__ = ["PlanConfig", "DEFAULT_MAX_INTERACTIONS"]

#: Default cap on plant runs (the paper needed 55 on the line).
DEFAULT_MAX_INTERACTIONS = 300


@dataclass
class PlanConfig:
    """Everything ``topto plan`` needs; every field has the CLI option of the same name.

    Limits are per joint in SI units ([rad/s], [rad/s²], [N·m]); None takes the
    default (URDF velocities, the robot's default accelerations — the paper's
    for ``topto6`` — and its default torques or the URDF efforts).
    """

    robot: str = "topto6"
    path: str = "line"
    plant: str = "pinocchio"
    #: ``topto-sarsa-plus`` (issue 8); the paper's own is ``topto-sarsa``.
    learner: str = "topto-sarsa-plus"
    constraints: str = "kinematic"
    grid: tuple[int, int] | None = None
    seed: int = 0
    episodes: int | None = None
    velocity: list[float] | None = None
    acceleration: list[float] | None = None
    torque: list[float] | None = None
    control_period: float = 1e-3
    learner_options: dict = field(default_factory=dict)
    plant_options: dict = field(default_factory=dict)
    out: str | None = None
    #: Mismatch profile (name or TOML file) for plants that take one; None: ``default``.
    mismatch: str | None = None
    #: Most runs on the plant, the step-1 run included (1: step 1 only).
    max_interactions: int = DEFAULT_MAX_INTERACTIONS
    #: Step 2's update (``transition``: fewest runs on the benchmarks; the paper's is ``paper``).
    update: str = "transition"
    #: Options of the update.
    update_options: dict = field(default_factory=dict)
    #: Model-based planners (``toppra``, ``dp-torque``) planned on the nominal model and run
    #: on the plant after the loop, for comparison.
    baselines: list = field(default_factory=list)
    #: Runs of the final trajectory after its first clean one that must be clean too.
    verify: int = 0
    #: A measured sample is over when it passes (1 − torque_margin) × the limit.
    torque_margin: float = 0.0
    #: Odd window of the running median of |τ| before comparing (1: none).
    torque_filter: int = 1
    #: Every plant's hard torque ceiling, × the torque limit: a run is cut off where it passes it.
    torque_trip: float = 3.0
    #: ``stop`` (a trip ends the loop) or ``mark`` (the trip is a violation to learn from).
    on_trip: str = "stop"


#: Accepted control periods [s]: 10 µs (fast drives) to 100 ms.
MIN_CONTROL_PERIOD, MAX_CONTROL_PERIOD = 1e-5, 0.1


def check_config(config: PlanConfig) -> None:
    """Every value of ``config`` in its range, or a one-line ConfigError naming it."""
    from topto.baselines import BASELINES

    grid = config.grid
    if grid is not None and not (isinstance(grid, (tuple, list)) and len(grid) == 2
                                 and all(isinstance(v, int) and not isinstance(v, bool) for v in grid)):
        raise ConfigError(f"grid must be two integers N x M, got {grid!r}")
    if isinstance(config.seed, bool) or not isinstance(config.seed, int) or not 0 <= config.seed < 2 ** 63:
        raise ConfigError(f"seed must be an integer in [0, 2^63), got {config.seed!r}")
    period = config.control_period
    if not isinstance(period, (int, float)) or not (MIN_CONTROL_PERIOD <= period <= MAX_CONTROL_PERIOD):
        raise ConfigError(f"control period must be between {MIN_CONTROL_PERIOD:g} and "
                          f"{MAX_CONTROL_PERIOD:g} s, got {period!r}")
    runs = config.max_interactions
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= 100_000:
        raise ConfigError(f"max interactions must be an integer in [1, 100000], got {runs!r}")
    if isinstance(config.verify, bool) or not isinstance(config.verify, int) or not 0 <= config.verify <= 1000:
        raise ConfigError(f"verify must be an integer in [0, 1000], got {config.verify!r}")
    margin, window = config.torque_margin, config.torque_filter
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 <= margin < 0.5:
        raise ConfigError(f"torque margin must be a number in [0, 0.5), got {margin!r}")
    if isinstance(window, bool) or not isinstance(window, int) or window < 1 or window % 2 == 0 or window > 101:
        raise ConfigError(f"torque filter must be an odd integer in [1, 101], got {window!r}")
    if not isinstance(config.baselines, (list, tuple)):
        raise ConfigError(f"baselines must be a list of names, got {config.baselines!r}")
    unknown = [str(b) for b in config.baselines if b not in BASELINES]
    if unknown:
        raise ConfigError(f"unknown baseline {', '.join(unknown)} (known: {', '.join(BASELINES)})")
