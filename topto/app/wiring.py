"""From the names of a :class:`PlanConfig` to objects: registry look-ups, checks, creation.

:func:`preflight` resolves every name and checks every value before any work, so a
typo fails at once (``plan`` calls it first; ``topto sweep`` calls it for every case
before anything runs). Objects are created by :func:`create`, which turns a plugin's
bad target or bad arguments into one line.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from topto.app.options import DEFAULT_MISMATCH, PlanConfig, check_config
from topto.core.errors import ConfigError, ToptoError, first_line
from topto.core.path import Path
from topto.learners.base import Learner, learner_keywords
from topto.plants.base import Plant
from topto.plants.context import PlantContext
from topto.plants.mismatch import load_profile
from topto.plugins import get_registry
from topto.updates.base import Update

__all__ = ["Checked", "preflight", "create", "learner_for", "plant_context", "load_path",
           "RESERVED_PLANT_OPTIONS"]

#: Plant arguments set by topto itself (from the plant context), with the option that sets them.
RESERVED_PLANT_OPTIONS = {
    "robot": "--robot", "control_period": "--control-period", "seed": "--seed", "mismatch": "--mismatch",
    "torque_limit": "--torque-limit", "velocity_limit": "--vel-limit", "run_dir": "--out",
    "torque_ceiling": "--torque-trip", "trip": "--torque-trip", "on_trip": "--on-trip",
}


@dataclass
class Checked:
    """What :func:`preflight` resolved: the registry, the factories, the update, the mismatch profile."""

    registry: object
    path_name: str
    path_file: str | None
    factories: dict
    update: Update
    profile: object

    def path(self, robot) -> Path:
        """The configured path, built for ``robot``."""
        path = create(self, "path", robot, **({"file": self.path_file} if self.path_file else {}))
        if path.dof != robot.dof:
            raise ConfigError(f"path {self.path_name} has {path.dof} joints, robot {robot.name} has {robot.dof}")
        return path


def _path_name_and_file(name: str, registry) -> tuple[str, str | None]:
    """A registered path name, or else a program (a folder or a ``.toml``) for the ``program``
    path, or a waypoint file for the ``joint`` path."""
    if name not in registry.names("path") and (os.path.isdir(name) or name.lower().endswith(".toml")):
        return "program", name
    if name not in registry.names("path") and (
            name.lower().endswith((".csv", ".json")) or os.sep in name or os.path.exists(name)):
        return "joint", name
    return name, None


def preflight(config: PlanConfig, registry=None) -> Checked:
    """Resolve every name and check every value of ``config``.

    Raises:
        ConfigError, UnknownNameError: one line naming what is wrong.
    """
    reg = registry or get_registry()
    check_config(config)
    path_name, path_file = _path_name_and_file(config.path, reg)
    factories = {"path": (path_name, reg.get("path", path_name)),
                 "learner": (config.learner, reg.get("learner", config.learner)),
                 "constraints": (config.constraints, reg.get("constraints", config.constraints)),
                 "plant": (config.plant, reg.get("plant", config.plant))}
    checked = Checked(reg, path_name, path_file, factories, None, None)     # type: ignore[arg-type]
    factories["update"] = (config.update, reg.get("update", config.update))
    checked.update = create(checked, "update", **config.update_options)
    for key, option in RESERVED_PLANT_OPTIONS.items():
        if key in config.plant_options:
            how = "topto sets it (--out)" if key == "run_dir" else f"use {option}"
            raise ConfigError(f"'{key}' is not a plant option: {how}")
    plant = factories["plant"][1]
    takes_mismatch = _is(plant, Plant) and plant.takes_mismatch
    if config.mismatch is not None and not takes_mismatch:
        raise ConfigError(f"plant '{config.plant}' takes no mismatch profile (it is not simulated)")
    if takes_mismatch:
        checked.profile = load_profile(DEFAULT_MISMATCH if config.mismatch is None else config.mismatch)
    if config.start_velocity > 0.0 or config.end_velocity > 0.0:
        given = "--start-velocity/--end-velocity"
        if not checked.update.continuous:
            raise ConfigError(f"{given} with update '{config.update}': it learns on the grid, whose paths run from "
                              f"rest to rest; use --update torque-map")
        if not (_is(plant, Plant) and plant.moving_ends):
            raise ConfigError(f"{given}: plant '{config.plant}' runs every trajectory from rest to rest (a real "
                              f"arm is at rest before and after a run); use a simulated plant (mujoco, pybullet, "
                              f"pinocchio), or plan the moves as one program (--path FOLDER)")
    learner = factories["learner"][1]
    if config.episodes is not None and _is(learner, Learner) and not learner.episode_cap:
        raise ConfigError(f"learner '{config.learner}' has no episode cap: drop --episodes")
    return checked


def _is(factory, base: type) -> bool:
    return isinstance(factory, type) and issubclass(factory, base)


def create(checked: Checked, kind: str, *args, **kwargs):
    """Create the ``kind`` object the configuration names; a plugin's bad target or arguments are one line.

    A plant target that is a :class:`~topto.plants.base.Plant` subclass is created with its
    :meth:`~topto.plants.base.Plant.from_context`; any other target is called.
    """
    name, factory = checked.factories[kind]
    entry = checked.registry.entry(kind, name)
    if kind == "plant" and _is(factory, Plant):
        factory = factory.from_context
    if not callable(factory):
        raise ConfigError(f"{kind} '{name}' (plugin {entry.plugin}) is not callable: {entry.target!r}")
    try:
        return factory(*args, **kwargs)
    except ToptoError:
        raise
    except TypeError as exc:
        unknown = re.search(r"unexpected keyword argument '(\w+)'", str(exc))
        if unknown:
            raise ConfigError(f"{kind} '{name}' has no option {unknown.group(1)}") from None
        if "takes no arguments" in str(exc) and kwargs:
            raise ConfigError(f"{kind} '{name}' has no option {', '.join(sorted(kwargs))} (it takes none)") from None
        raise ConfigError(f"{kind} '{name}' (plugin {entry.plugin}) could not be created: "
                          f"{first_line(exc)}") from None
    except (ValueError, ArithmeticError) as exc:
        raise ConfigError(f"{kind} '{name}' (plugin {entry.plugin}) could not be created: "
                          f"{first_line(exc)}") from None


def learner_for(checked: Checked, config: PlanConfig) -> Learner:
    """The configured learner; ``seed`` and ``max_episodes`` are passed where the learner declares them."""
    keywords = learner_keywords(checked.factories["learner"][1], config.seed, config.episodes)
    return create(checked, "learner", **{**keywords, **config.learner_options})


def plant_context(config: PlanConfig, robot, limits: dict, profile, run_dir: str) -> PlantContext:
    """The context every plant is created with."""
    return PlantContext(robot, config.control_period, config.seed, limits["torque"], limits["velocity"],
                        limits["acceleration"], profile, run_dir, config.torque_trip, config.on_trip,
                        limits.get("jerk"))


def load_path(config: PlanConfig, robot, registry=None) -> Path:
    """The path ``config`` names (a registered path or a waypoint file), built for ``robot``."""
    reg = registry or get_registry()
    name, file = _path_name_and_file(config.path, reg)
    checked = Checked(reg, name, file, {"path": (name, reg.get("path", name))}, None, None)  # type: ignore[arg-type]
    return checked.path(robot)
