"""topto.testing catches what it promises to catch: each rule is broken once by a test fake."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from topto.core.measurement import Measurement
from topto.learners.base import Learner, LearnResult
from topto.learners.dp import DPLearner
from topto.paths.spline import SplinePath
from topto.plants.base import SimulatedPlant
from topto.plants.pinocchio_plant import PinocchioPlant
from topto.testing import (
    ContractError,
    LearnerContract,
    PathContract,
    PlantContract,
    check_learner,
    check_path,
    check_plant,
    demo_trajectory,
    small_problem,
)


class FakeBrokenPlant(SimulatedPlant):
    """Test fake: the nominal model's torques, broken in the way ``flaw`` names."""

    name = "fake-broken"

    def __init__(self, robot, flaw=None):
        self.robot, self.dof, self.flaw = robot, robot.dof, flaw
        self.control_period = 1e-3
        self._inner = PinocchioPlant(robot)

    def execute(self, trajectory):
        if self.flaw == "no-dof-check" and trajectory.path.dof != self.dof:
            raise IndexError("index 6 is out of bounds")
        if self.flaw != "runs-when-closed":
            ref, _ = self._begin(trajectory)
        else:
            ref = trajectory.sample(self.control_period)
        tau = self._inner.execute(trajectory).tau.copy()
        t, q = ref.t, ref.q
        if self.flaw == "zero-torque":
            tau[:] = 0.0
        elif self.flaw == "reversed":
            tau = -tau
        elif self.flaw == "unseeded":
            tau += np.random.default_rng().normal(size=tau.shape)
        elif self.flaw == "short":
            t, q, tau = t[: len(t) // 2], q[: len(t) // 2], tau[: len(t) // 2]
        elif self.flaw in ("every-4-ms", "every-10-ms"):
            every = 4 if self.flaw == "every-4-ms" else 10
            pick = np.r_[np.arange(0, t.size, every), t.size - 1] if (t.size - 1) % every else \
                np.arange(0, t.size, every)
            t, q, tau = t[pick], q[pick], tau[pick]
        elif self.flaw == "off-path":
            q = q + 0.2
        elif self.flaw == "starts-at-rest" and trajectory.moving_ends:
            q = q.copy()
            q[1] = q[0]                 # the arm still stood at the first sample after the start
        return Measurement(t=t, q=q, tau=tau, info={"bad": object()} if self.flaw == "info" else {})

    def describe(self):
        return {"name": self.name, "robot": self.robot} if self.flaw == "describe" else super().describe()

    def save_model(self, directory):
        return [f"{directory}/never-written.xml"] if self.flaw == "save_model" else []


@pytest.mark.parametrize("flaw, rule", [
    ("zero-torque", "measured torques follow the robot's model"),
    ("reversed", "measured torques follow the robot's model"),
    ("unseeded", "same seed"),
    ("short", "cover the trajectory"),
    ("every-10-ms", "no sample for 0.01 s"),
    ("off-path", "within 0.05 rad of the reference"),
    ("runs-when-closed", "closed plant refuses"),
    ("no-dof-check", "wrong number of joints is refused with a ToptoError, not IndexError"),
    ("describe", "describe"),
    ("info", "measurement.info is JSON-ready"),
    ("save_model", "save_model"),
    ("starts-at-rest", "starts the arm at the trajectory's first velocity"),
])
def test_check_plant_names_the_broken_rule(robot, flaw, rule):
    trajectory = demo_trajectory(robot)
    with pytest.raises(ContractError, match=rule.replace("(", r"\(")):
        check_plant(FakeBrokenPlant(robot, flaw), trajectory, factory=lambda: FakeBrokenPlant(robot, flaw))


def test_a_plant_measuring_every_4_ms_keeps_the_contract(robot):
    """A bus cycle slower than the control period is fine, as long as no gap passes 5 periods."""
    check_plant(FakeBrokenPlant(robot, "every-4-ms"), factory=lambda: FakeBrokenPlant(robot, "every-4-ms"))


def test_check_plant_passes_a_good_plant(robot):
    check_plant(FakeBrokenPlant(robot), factory=lambda: FakeBrokenPlant(robot))


class FakeLearner(Learner):
    """Test fake: dp's path, broken in the way ``flaw`` names."""

    name = "fake-learner"

    def __init__(self, flaw=None, seed=0):
        self.flaw, self.seed = flaw, seed

    def learn(self, problem, *, state=None, progress=None):
        best = DPLearner().learn(problem)
        path = best.path.copy()
        if self.flaw == "jump":
            path[5] = problem.grid.shape[1] - 1
        if self.flaw == "slow":      # a feasible but slower path: the lowest velocity everywhere
            path = _slowest(problem)
        if self.flaw == "random":     # the optimum or the next best, by call: ignores the seed
            if next(CALLS) % 2:
                marked = np.zeros(problem.grid.shape, bool)
                marked[problem.grid.shape[0] // 3, path[problem.grid.shape[0] // 3]] = True
                path = DPLearner().learn(problem.with_marked(marked)).path
        sd = problem.grid.sd[path]
        T = float(np.sum(2 * np.diff(problem.grid.s) / (sd[1:] + sd[:-1])))
        if self.flaw == "wrong-T":
            T *= 0.9
        if self.flaw == "no-timing":
            return LearnResult(self.name, path, T, "converged", learn_s=None, episodes=-5)
        return LearnResult(self.name, path, T, "converged")


CALLS = itertools.count()


def _slowest(problem):
    n = problem.grid.shape[0]
    path = np.zeros(n, np.int64)
    path[1:-1] = 1
    return path


@pytest.mark.parametrize("flaw, rule", [
    ("jump", "is an allowed action"),
    ("slow", "within 5.0% of the grid optimum"),
    ("wrong-T", "is the path's time"),
    ("random", "same seed gives the same path"),
    ("no-timing", "learn_s is a time"),
])
def test_check_learner_names_the_broken_rule(flaw, rule):
    with pytest.raises(ContractError, match=rule):
        check_learner(lambda seed=0: FakeLearner(flaw, seed))


def test_check_learner_needs_relearning_to_avoid_marks():
    """dp's path ignoring the marks would re-enter a marked state."""

    class Stubborn(FakeLearner):
        def learn(self, problem, *, state=None, progress=None):
            if state is None:
                first = DPLearner().learn(problem)
                return LearnResult(self.name, first.path, first.T, "solved", state=first)
            return state      # the old result, marks ignored

    with pytest.raises(ContractError, match="feasible|avoids the state"):
        check_learner(Stubborn)


def test_check_path_catches_wrong_derivatives():
    good = small_problem()[1]

    class Doubled(SplinePath):
        def derivatives(self, s):
            q, dq, ddq = super().derivatives(s)
            return q, 2 * dq, ddq

    class FlatEnd(SplinePath):       # q'' lost on the last 40% of the path
        def derivatives(self, s):
            q, dq, ddq = super().derivatives(s)
            ddq = np.where(np.asarray(s)[:, None] > 0.6, 0.0, ddq)
            return q, dq, ddq

    check_path(good)
    knots = np.linspace(0, 1, 21)
    for broken, rule in ((Doubled, "q' agrees"), (FlatEnd, "q'' agrees")):
        with pytest.raises(ContractError, match=rule):
            check_path(broken(knots, good.q(knots), list(good.joint_names)))
    # A quadratic spline (q'' jumps at its knots) is a correct path.
    check_path(SplinePath(knots, good.q(knots), list(good.joint_names), degree=2))


def test_base_classes_run_the_checks(robot):
    """What a plugin author gets by subclassing (the fixtures given by hand here)."""
    PlantContract().test_plant_keeps_the_contract(lambda: FakeBrokenPlant(robot), None, True, 0.5)
    LearnerContract().test_learner_keeps_the_contract(lambda seed=0: FakeLearner(None, seed), 0.05)
    PathContract().test_path_keeps_the_contract(small_problem()[1], None)
    with pytest.raises(ContractError):
        PlantContract().test_plant_keeps_the_contract(lambda: FakeBrokenPlant(robot, "short"), None, True, 0.5)
    # A real robot's noise cannot repeat: the determinism rule can be turned off.
    PlantContract().test_plant_keeps_the_contract(lambda: FakeBrokenPlant(robot, "unseeded"), None, False, 0.5)
