"""``pinocchio``: a plant that "measures" the exact inverse dynamics of a perturbed model.

With the ``none`` profile it returns the nominal model's torques, the reference
the simulators are compared against. With a mismatch profile it is the
model-free counterpart of a perfect servo: the torques the perturbed arm needs to
follow the reference exactly, plus friction and the torque sensor's bias and noise.
"""

from __future__ import annotations

import numpy as np

from topto.core.measurement import Measurement
from topto.core.trajectory import Trajectory
from topto.plants.base import SimulatedPlant, check_period_and_seed, realise_mismatch
from topto.plants.mismatch import perturbed_model
from topto.robots.robot import inverse_dynamics

__all__ = ["PinocchioPlant"]


class PinocchioPlant(SimulatedPlant):
    """Torques ``τ = M̃(q) q̈ + C̃(q, q̇) q̇ + g̃(q) + B q̇ + F_c sign(q̇)``, read by a biased, noisy sensor.

    The tilde terms are the perturbed rigid-body model (rotor inertia included);
    one sample per control period, at the reference (the tracking is perfect).

    Args:
        robot: A loaded :class:`~topto.robots.robot.Robot`.
        control_period: Sample period [s].
        seed: Seed of the sensor noise (one stream per execution).
        mismatch: Mismatch profile (name, TOML file or object); ``none``: the nominal model.
        torque_limit, velocity_limit: Per-joint limits that relative profiles refer to.
    """

    name = "pinocchio"

    def __init__(self, robot, *, control_period: float = 1e-3, seed: int = 0, mismatch="none",
                 torque_limit=None, velocity_limit=None):
        self.control_period, self.seed = check_period_and_seed(self.name, control_period, seed)
        self.robot = robot
        self.perturbation = realise_mismatch(mismatch, robot, torque_limit, velocity_limit)
        self._model = perturbed_model(robot, self.perturbation)
        self._data = self._model.createData()
        self.dof = self._model.nv

    def execute(self, trajectory: Trajectory) -> Measurement:
        ref, rng = self._begin(trajectory)
        tau = inverse_dynamics(self._model, self._data, ref.q, ref.qd, ref.qdd)
        tau += self.perturbation.friction(ref.qd)
        measured = self.perturbation.sensor(tau, rng)
        zero = np.zeros(self._model.nv)
        return Measurement(t=ref.t, q=ref.q, tau=measured,
                           info={"plant": self.name, "mode": "inverse-dynamics",
                                 "tracking_error_max": zero.tolist(),
                                 "tracking_error_rms": zero.tolist()})

    def true_torque(self, q, qd, qdd) -> np.ndarray:
        """The perturbed arm's exact joint torques at one state, friction included [N·m]."""
        tau = inverse_dynamics(self._model, self._data, np.atleast_2d(q), np.atleast_2d(qd), np.atleast_2d(qdd))[0]
        return tau + self.perturbation.friction(qd)

    def describe(self) -> dict:
        return {"name": self.name, "control_period": self.control_period, "seed": self.seed,
                "tracking": "ideal", "mismatch": self.perturbation.to_dict()}

    def save_model(self, directory: str) -> list[str]:
        """The perturbed inertias, rotor inertia and friction as JSON."""
        import os

        from topto.core.files import write_json

        m = self._model
        bodies = [{"joint": m.names[k], "mass": float(m.inertias[k].mass),
                   "com": m.inertias[k].lever.tolist(),
                   "inertia_about_com": m.inertias[k].inertia.tolist()}
                  for k in range(1, m.njoints)]
        target = os.path.join(directory, "plant_model.json")
        write_json(target, {"plant": self.name, "bodies": bodies,
                            "armature": m.armature.tolist(),
                            "perturbation": self.perturbation.to_dict()})
        return [target]
