"""The :class:`Plant` interface: something that executes a trajectory and measures torques."""

from __future__ import annotations

import abc
from typing import ClassVar

import numpy as np

from topto.core.checks import check_number
from topto.core.errors import ConfigError
from topto.core.measurement import Measurement
from topto.core.trajectory import Trajectory
from topto.plants.context import PlantContext
from topto.plants.mismatch import Perturbation, load_profile, perturbed_model
from topto.robots.robot import Robot

__all__ = ["Plant", "SimulatedPlant", "realise_mismatch", "check_period_and_seed"]


class Plant(abc.ABC):
    """A robot, real or simulated, that runs trajectories.

    Implementations set ``name`` and ``control_period`` and implement
    :meth:`execute`. Plants are context managers; :meth:`close` is idempotent.

    topto creates a plant with :meth:`from_context` (a
    :class:`~topto.plants.context.PlantContext` and the user's ``--plant-opt``
    options) and wraps it in the safety gate and the torque trip
    (:mod:`topto.plants.wrappers`), which every plant gets: a plant itself never
    needs to check kinematic limits or the torque ceiling.
    """

    #: Registry name.
    name: str = "plant"
    #: Period at which the trajectory is commanded and torques are measured [s].
    control_period: float = 1e-3
    #: A simulated plant realises a mismatch profile (``--mismatch``); others refuse one.
    takes_mismatch: ClassVar[bool] = False
    #: The plant can run a trajectory that starts or ends moving (``--start-velocity``,
    #: ``--end-velocity``): it starts the arm in the trajectory's first state, velocity included,
    #: and after a moving end goes on at the velocity handed over until its last sample
    #: (:meth:`~topto.core.trajectory.Trajectory.sample`). A simulator can; an arm that is at
    #: rest before and after every run cannot, and the safety gate refuses it such a trajectory.
    moving_ends: ClassVar[bool] = False

    @classmethod
    def from_context(cls, context: PlantContext, **options) -> "Plant":
        """The plant for ``context`` with the user's ``options``.

        The default calls ``cls(robot, control_period=…, seed=…, **options)``, adding
        ``mismatch``, ``torque_limit`` and ``velocity_limit`` when :attr:`takes_mismatch`.
        Override it to read other fields (``run_dir``, ``torque_trip``…).
        """
        if cls.takes_mismatch:
            options = {"mismatch": context.mismatch, "torque_limit": context.torque_limit,
                       "velocity_limit": context.velocity_limit, **options}
        # The subclass defines the constructor this calls (the ABC has none of its own).
        return cls(context.robot, control_period=context.control_period, seed=context.seed,  # type: ignore[call-arg]
                   **options)

    @abc.abstractmethod
    def execute(self, trajectory: Trajectory) -> Measurement:
        """Run ``trajectory`` and return what was measured, one sample per control period."""

    def close(self) -> None:
        """Release the plant's resources (safe to call more than once)."""

    def continue_after(self, runs: int) -> None:
        """Called before the first run of a resumed session: ``runs`` executions were made
        by earlier sessions. A seeded plant continues its per-run noise streams from there,
        so that a resumed loop measures what an uninterrupted one would (default: nothing)."""

    @property
    def reference_period(self) -> float:
        """Finest period at which the plant reads the trajectory [s] (default: its control period).

        A plant whose servo interpolates the reference between control samples (a simulated drive
        at its physics rate) says so here: the safety gate checks the trajectory at this period.
        """
        return self.control_period

    @property
    def max_sample_gap(self) -> float:
        """Longest time between two measured samples the plant may return [s]
        (default 5 control periods); topto refuses a measurement with a longer gap."""
        return 5 * self.control_period

    def describe(self) -> dict:
        """JSON-ready description for ``summary.json``."""
        return {"name": self.name, "control_period": self.control_period}

    def true_dynamics(self) -> dict | None:
        """What the plant really is, for the ``oracle`` baseline, or None if unknown (a real robot)."""
        return None

    def save_model(self, directory: str) -> list[str]:
        """Write the model exactly as the plant simulates it into ``directory``; return the files.

        Real plants have nothing to write and return ``[]``.
        """
        return []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class SimulatedPlant(Plant):
    """What every simulated plant shares: the reference it runs and a noise stream per run.

    Subclasses set ``seed`` and ``dof``; :meth:`close` makes further runs an error.
    """

    takes_mismatch = True
    moving_ends = True
    seed: int = 0
    dof: int = 0
    #: Set by each subclass: the robot it simulates and the mismatch realised for it.
    robot: Robot
    perturbation: Perturbation
    _executions: int = 0
    _closed: bool = False

    def _begin(self, trajectory: Trajectory):
        """Check a run can start; return the reference sampled at the control period and
        the run's noise generator (one stream per run: repeated runs differ, seeded sessions repeat)."""
        if self._closed:
            raise ConfigError(f"{self.name} plant is closed")
        if trajectory.path.dof != self.dof:
            raise ConfigError(f"trajectory has {trajectory.path.dof} joints, the robot {self.dof}")
        rng = np.random.default_rng([self.seed, self._executions])
        self._executions += 1
        return trajectory.sample(self.control_period), rng

    def continue_after(self, runs: int) -> None:
        self._executions = int(runs)

    def close(self) -> None:
        self._closed = True

    def true_dynamics(self) -> dict:
        """What the plant really is, for the oracle: ``model`` (the perturbed Pinocchio model,
        rotor inertia included), ``coulomb`` [N·m], ``viscous`` [N·m·s/rad], ``bias`` [N·m]."""
        p = self.perturbation
        return {"model": perturbed_model(self.robot, p), "coulomb": np.asarray(p.coulomb, float),
                "viscous": np.asarray(p.damping, float), "bias": np.asarray(p.bias, float)}


def realise_mismatch(mismatch, robot, torque_limit=None, velocity_limit=None) -> Perturbation:
    """A profile (name, file, object or None) realised for ``robot``.

    Relative profile values are taken against ``torque_limit`` / ``velocity_limit``
    (default: the URDF's effort and velocity limits).
    """
    profile = load_profile(mismatch)
    tau = robot.effort if torque_limit is None else np.asarray(torque_limit, dtype=float)
    vel = robot.velocity if velocity_limit is None else np.asarray(velocity_limit, dtype=float)
    return profile.realise(robot.armature, tau, vel)


def check_period_and_seed(plant: str, control_period, seed) -> tuple[float, int]:
    """Validated control period [s] and seed, or a one-line ConfigError naming the plant."""
    where = f"{plant} plant: "
    period = check_number(control_period, "control_period", 0, 1.0, lo_open=True, unit="s", where=where)
    return float(period), int(check_number(seed, "seed", 0, integer=True, where=where))
