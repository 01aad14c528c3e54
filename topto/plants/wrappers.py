"""What every plant gets, whatever it is: wrappers applied once, by topto, around the plant.

- :class:`SafetyGate`: nothing over a joint position, velocity or acceleration limit
  is ever sent (the trajectory is checked at the finest period the plant reads it,
  :attr:`~topto.plants.base.Plant.reference_period`, never coarser than 1 ms), and a
  measurement that does not observe the whole run (samples missing, a gap, the wrong
  joints) is refused.
- :class:`TorqueTrip`: a run whose measured torque passes ``torque_trip`` × the
  limit is cut off at that sample (:class:`~topto.core.errors.DriveFault` of kind
  ``over-torque``, with the samples up to it), for every plant the same. Plants
  that can stop physically at the ceiling (simulated drives, a drive's 0x6072) read
  it from the :class:`~topto.plants.context.PlantContext` too.

:func:`wrap` applies both, the gate outermost.
"""

from __future__ import annotations

import numpy as np

from topto.core.errors import DriveFault, PlantError
from topto.core.measurement import Measurement
from topto.core.safety import SafetyError, check_before_execution, check_sample_count
from topto.core.trajectory import Trajectory
from topto.plants.base import Plant
from topto.plants.context import PlantContext

__all__ = ["PlantWrapper", "SafetyGate", "TorqueTrip", "wrap", "GATE_PERIOD"]

#: The safety gate never samples a trajectory coarser than this [s].
GATE_PERIOD = 1e-3


class PlantWrapper(Plant):
    """A plant that runs through another one (Gymnasium's ``Wrapper``); ``inner`` is the wrapped plant."""

    def __init__(self, inner: Plant):
        self.inner = inner
        self.name = inner.name
        self.takes_mismatch = inner.takes_mismatch
        self.moving_ends = inner.moving_ends

    @property
    def control_period(self) -> float:       # type: ignore[override]
        return self.inner.control_period

    @property
    def max_sample_gap(self) -> float:
        return self.inner.max_sample_gap

    @property
    def reference_period(self) -> float:
        return self.inner.reference_period

    @property
    def unwrapped(self) -> Plant:
        """The plant under every wrapper."""
        inner = self.inner
        return inner.unwrapped if isinstance(inner, PlantWrapper) else inner

    def execute(self, trajectory: Trajectory) -> Measurement:
        return self.inner.execute(trajectory)

    def continue_after(self, runs: int) -> None:
        self.inner.continue_after(runs)

    def describe(self) -> dict:
        return self.inner.describe()

    def save_model(self, directory: str) -> list[str]:
        return self.inner.save_model(directory)

    def true_dynamics(self) -> dict | None:
        return self.inner.true_dynamics()

    def close(self) -> None:
        self.inner.close()


class SafetyGate(PlantWrapper):
    """Refuses (:class:`~topto.core.safety.SafetyError`) a trajectory over a kinematic limit (jerk included),
    and (:class:`~topto.core.errors.PlantError`) a measurement that does not cover the run.

    Args:
        inner: The plant.
        context: Robot and limits; its control period bounds the check's period.
    """

    def __init__(self, inner: Plant, context: PlantContext):
        super().__init__(inner)
        self.context = context

    @property
    def period(self) -> float:
        """Period of the check [s]: the finest at which the plant reads the trajectory, never coarser than 1 ms."""
        return min(self.inner.reference_period, GATE_PERIOD, self.context.control_period)

    def check(self, trajectory: Trajectory) -> None:
        """Raise SafetyError if ``trajectory`` must not be sent (or ConfigError if it is absurdly long)."""
        ctx = self.context
        if trajectory.moving_ends and not self.inner.moving_ends:
            # The arm is at rest before the run: a reference that starts at speed is a step in q̇.
            raise SafetyError(f"not sent to the plant: the trajectory starts at ṡ = {trajectory.sd[0]:g} /s and "
                              f"ends at {trajectory.sd[-1]:g} /s, but plant '{self.name}' runs every trajectory "
                              f"from rest to rest")
        check_sample_count(trajectory, ctx.robot.dof, self.period)
        limits = {"velocity": ctx.velocity_limit, "acceleration": ctx.acceleration_limit, "jerk": ctx.jerk_limit}
        check_before_execution(trajectory.sample(self.period), ctx.robot, limits)

    def execute(self, trajectory: Trajectory) -> Measurement:
        self.check(trajectory)
        measurement = self.inner.execute(trajectory)
        problem = self.coverage_problem(measurement, trajectory)
        if problem:
            raise PlantError(problem)
        return measurement

    def coverage_problem(self, measurement: Measurement, trajectory: Trajectory) -> str | None:
        """Why ``measurement`` does not observe ``trajectory``'s run, or None."""
        dof = self.context.robot.dof
        if measurement.dof != dof:
            return f"measured {measurement.dof} joints, the robot has {dof}"
        return measurement.coverage_problem(trajectory.duration, self.inner.control_period,
                                            self.inner.max_sample_gap)


class TorqueTrip(PlantWrapper):
    """Cuts a run off at the first sample whose |τ| passes ``context.torque_trip`` × the limit."""

    def __init__(self, inner: Plant, context: PlantContext):
        super().__init__(inner)
        self.ceiling = context.torque_ceiling
        self.joint_names = context.robot.joint_names
        self.trip = context.torque_trip

    def execute(self, trajectory: Trajectory) -> Measurement:
        measurement = self.inner.execute(trajectory)
        over = np.any(np.abs(measurement.tau) > self.ceiling, axis=1)
        if not over.any():
            return measurement
        k = int(np.argmax(over))
        j = int(np.argmax(np.abs(measurement.tau[k]) / self.ceiling))
        cut = Measurement(measurement.t[:k + 1], measurement.q[:k + 1], measurement.tau[:k + 1],
                          {**measurement.info, "partial": True})
        raise DriveFault(f"{self.name} plant: {self.joint_names[j]} torque {measurement.tau[k, j]:.4g} N·m passed "
                         f"the ceiling {self.ceiling[j]:.4g} N·m (torque trip {self.trip:g} × the limit) at "
                         f"t = {measurement.t[k]:.4g} s: the run was cut off", kind="over-torque", measurement=cut)


def wrap(plant: Plant, context: PlantContext) -> SafetyGate:
    """``plant`` inside the torque trip inside the safety gate: what topto runs trajectories on."""
    return SafetyGate(TorqueTrip(plant, context), context)
