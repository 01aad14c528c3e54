"""What topto tells a plant when it creates one: a frozen :class:`PlantContext`.

A plant factory receives the context and its own options (``--plant-opt``):
``PlantClass.from_context(context, **options)``. New fields may be added to the
context; a plant reads the ones it needs, so a new field never breaks a plugin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topto.core.arrays import frozen_array
from topto.plants.mismatch import MismatchProfile
from topto.robots.robot import Robot

__all__ = ["PlantContext", "DEFAULT_TORQUE_TRIP", "TRIP_POLICIES"]

#: The hard torque ceiling of every plant, × the torque limit: a run whose torque passes
#: it is cut off there (a simulated drive's protective stop, a real drive's max torque 0x6072).
DEFAULT_TORQUE_TRIP = 3.0
#: What a trip means for the loop: ``stop`` ends it; ``mark`` counts the trip as a violation and goes on.
TRIP_POLICIES = ("stop", "mark")


@dataclass(frozen=True, eq=False)
class PlantContext:
    """Everything a plant may need from the plan that creates it.

    Attributes:
        robot: The robot the trajectories are for.
        control_period: Period at which trajectories are commanded and torques measured [s].
        seed: Seed of the plant's random streams (sensor noise) [-].
        torque_limit: Per-joint torque limits [N·m], shape ``(dof,)``.
        velocity_limit: Per-joint velocity limits [rad/s], shape ``(dof,)``.
        acceleration_limit: Per-joint acceleration limits [rad/s²], shape ``(dof,)``.
        mismatch: The mismatch profile a simulated plant realises (None: the plant is
            not simulated, or takes its own).
        run_dir: The run directory (a plant that hands trajectories out writes there).
        torque_trip: Torque ceiling × the torque limit at which a run is cut off [-].
        on_trip: ``stop`` or ``mark`` (see :data:`TRIP_POLICIES`).
        jerk_limit: Per-joint jerk limits [rad/s³], shape ``(dof,)``, or None (no jerk limit).
    """

    robot: Robot
    control_period: float
    seed: int
    torque_limit: np.ndarray
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    mismatch: MismatchProfile | None = None
    run_dir: str | None = None
    torque_trip: float = DEFAULT_TORQUE_TRIP
    on_trip: str = "stop"
    jerk_limit: np.ndarray | None = None

    def __post_init__(self):
        dof = self.robot.dof
        for name in ("torque_limit", "velocity_limit", "acceleration_limit"):
            object.__setattr__(self, name, frozen_array(getattr(self, name), name, shape=(dof,)))
        if self.jerk_limit is not None:
            object.__setattr__(self, "jerk_limit", frozen_array(self.jerk_limit, "jerk_limit", shape=(dof,)))

    @property
    def torque_ceiling(self) -> np.ndarray:
        """The torque at which a run is cut off, per joint [N·m]."""
        return self.torque_trip * self.torque_limit
