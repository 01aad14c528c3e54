"""A robot's kinematic and torque limits, with their defaults."""

from __future__ import annotations

import numpy as np

from topto.core.constraints import validate_limits
from topto.core.errors import ConfigError
from topto.robots import PAPER_ACCELERATION

__all__ = ["resolve_limits"]


def resolve_limits(robot, velocity=None, acceleration=None, torque=None, jerk=None) -> dict[str, np.ndarray]:
    """Per-joint limits with their defaults; one-line ConfigError when malformed. ``jerk`` has no
    default: the result has a ``"jerk"`` entry [rad/s³] only when it is given."""
    spec = robot.spec
    if acceleration is None:
        if spec is not None and spec.acceleration is not None:
            acceleration = spec.acceleration
        elif robot.dof == len(PAPER_ACCELERATION):
            acceleration = PAPER_ACCELERATION      # the paper's, for any 6-axis arm
        else:
            raise ConfigError(f"robot {robot.name} has {robot.dof} joints and no default "
                              f"acceleration limits: pass --acc-limit")
    if torque is None:
        torque = spec.torque if spec is not None and spec.torque is not None else robot.effort
    if velocity is None:
        velocity = robot.velocity
    limits = {
        "velocity": validate_limits(velocity, robot.dof, "velocity", "rad/s"),
        "acceleration": validate_limits(acceleration, robot.dof, "acceleration", "rad/s²"),
        "torque": validate_limits(torque, robot.dof, "torque", "N·m"),
    }
    if jerk is not None:
        limits["jerk"] = validate_limits(jerk, robot.dof, "jerk", "rad/s³")
    return limits
