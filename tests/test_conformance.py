"""Every registered plant, learner and path — built-in or installed plugin — passes topto.testing."""

from __future__ import annotations

import os

import numpy as np
import pytest

from topto.core.errors import BackendMissingError
from topto.plants.context import PlantContext
from topto.plants.mismatch import load_profile
from topto.plugins import Registry
from topto.robots.limits import resolve_limits
from topto.testing import check_learner, check_path, check_plant, demo_trajectory

REGISTRY = Registry.from_entry_points(autoload=True)

#: Learners that are not meant to reach the optimum's neighbourhood, and why; the rest of
#: the contract still applies to them.
LOOSE = {
    # The paper's classical SARSA (Alg. 2), kept as its baseline: it stops at the first two
    # equal greedy successes, 2.5–6× slower than the optimum (DESIGN.md §1, pitfall 7).
    "sarsa": 9.0,
}


def _load(kind, name):
    try:
        return REGISTRY.get(kind, name)
    except BackendMissingError as exc:
        pytest.skip(str(exc))


@pytest.mark.parametrize("name", REGISTRY.names("learner"))
def test_learner_conformance(name):
    check_learner(_load("learner", name), tolerance=LOOSE.get(name, 0.05))


@pytest.fixture
def joint_file(tmp_path, robot):
    lo, hi = robot.position_lower, robot.position_upper
    mid = 0.5 * (lo + hi)
    rows = [mid + f * 0.1 * (hi - lo) for f in (-1.0, -0.3, 0.2, 0.6, 1.0)]
    target = tmp_path / "waypoints.csv"
    target.write_text(",".join(robot.joint_names) + "\n"
                      + "\n".join(",".join(f"{v:.6f}" for v in row) for row in rows) + "\n")
    return str(target)


@pytest.mark.parametrize("name", REGISTRY.names("path"))
def test_path_conformance(name, robot, joint_file):
    factory = _load("path", name)
    program = os.path.join(os.path.dirname(__file__), os.pardir, "examples", "programs", "pick_place")
    options = {"joint": {"file": joint_file}, "program": {"file": program}}.get(name, {})
    check_path(factory(robot, **options), robot=robot)


def _answer_replay(run_dir, robot, trajectory, limits):
    """Stand in for the person at the robot: run 0's log, measured on the nominal model."""
    from topto.core.files import write_csv
    from topto.plants.pinocchio_plant import PinocchioPlant

    folder = run_dir / "replay" / "run-000"
    folder.mkdir(parents=True)
    m = PinocchioPlant(robot, mismatch="none").execute(trajectory)
    write_csv(str(folder / "torques.csv"), [("t", m.t), ("tau", m.tau), ("q", m.q)], robot.joint_names)


#: Plants that need the world prepared before they can run (here: a log to replay).
PREPARE = {"replay": _answer_replay}


@pytest.mark.parametrize("name", REGISTRY.names("plant"))
def test_plant_conformance(name, robot, tmp_path):
    factory = _load("plant", name)
    trajectory = demo_trajectory(robot)
    limits = resolve_limits(robot)
    if name in PREPARE:
        PREPARE[name](tmp_path, robot, trajectory, limits)

    def make():
        context = PlantContext(robot, 1e-3, 0, limits["torque"], limits["velocity"], limits["acceleration"],
                               load_profile("default"), str(tmp_path))
        return factory.from_context(context)

    check_plant(make(), trajectory, factory=make)


def test_demo_trajectory_is_safe_for_every_robot():
    """What check_plant sends by default passes topto's own safety gate."""
    from topto.core.safety import check_before_execution
    from topto.robots.robot import load_robot

    for name in REGISTRY.names("robot"):
        arm = load_robot(name, REGISTRY)
        trajectory = demo_trajectory(arm)
        limits = resolve_limits(arm)
        check_before_execution(trajectory.sample(1e-4), arm, limits)
        assert 0.05 < trajectory.duration < 2.0 and np.all(np.isfinite(trajectory.sd))
