"""Boundary velocities: a time law that starts or ends moving (``--start-velocity``, ``--end-velocity``)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import one_line_error, paper_constraints
from typer.testing import CliRunner

from topto.app.cli import app
from topto.core.errors import InfeasiblePath
from topto.core.measurement import Measurement
from topto.core.safety import SafetyError, kinematic_violation
from topto.core.topp import time_optimal
from topto.core.trajectory import Trajectory
from topto.plants.base import Plant
from topto.plants.context import PlantContext
from topto.plants.mujoco_plant import MujocoPlant
from topto.plants.pybullet_plant import PybulletPlant
from topto.plants.wrappers import wrap
from topto.robots import PAPER_ACCELERATION

runner = CliRunner()


@pytest.fixture(scope="module")
def cosine_rows(robot, cosine_path):
    return paper_constraints(robot, cosine_path)


def test_the_solve_starts_and_ends_at_the_boundary_velocities_within_every_limit(robot, cosine_path, cosine_rows):
    rest = time_optimal(cosine_rows, cosine_path)
    moving = time_optimal(cosine_rows, cosine_path, boundary=(0.5, 0.4))
    assert moving.sd[0] == 0.5 and moving.sd[-1] == pytest.approx(0.4, abs=1e-12)
    assert moving.moving_ends and not rest.moving_ends
    # Starting and ending at speed saves the time of speeding up and braking.
    assert moving.duration < rest.duration - 0.02
    sample = moving.sample(1e-3)
    assert sample.sd[0] == 0.5
    np.testing.assert_allclose(sample.qd[0], cosine_path.dq(0.0)[0] * 0.5, rtol=1e-12)
    assert kinematic_violation(sample, robot.joint_names, robot.position_lower, robot.position_upper,
                               robot.velocity * (1 + 1e-6), np.asarray(PAPER_ACCELERATION) * (1 + 1e-6)) is None
    # After T the sample holds the law's state at T: the state handed over.
    after = moving.at(np.array([moving.duration, moving.duration + 0.001]))
    assert np.all(after.s == 1.0) and np.allclose(after.sd, 0.4) and np.all(after.sdd == moving.segment_sdd[-1])
    # ... q going on at the velocity handed over (a reference held at q(1) is a spike for a servo).
    np.testing.assert_allclose(after.q[1], after.q[0] + 0.001 * after.qd[0], rtol=1e-12)
    np.testing.assert_allclose(after.q[0], cosine_path.q(1.0)[0], atol=1e-12)


@pytest.mark.parametrize("fraction", [0.5, 0.9])
def test_near_the_most_the_ends_allow_every_sample_keeps_the_limits_after_the_end_too(robot, fraction):
    from topto.app.options import PlanConfig
    from topto.app.wiring import load_path
    from topto.core.constraints import KinematicConstraints
    from topto.robots.limits import resolve_limits

    # The pick-and-place's end: q″ ṡ² alone is over joint 2's acceleration limit at 0.9 of the
    # most ṡ there, which the law's own s̈ brings back within it (a sample after T at s̈ = 0 was 3% over).
    path = load_path(PlanConfig(path=os.path.join(os.path.dirname(__file__), os.pardir, "examples", "paths",
                                                  "topto6_pick_place.csv")), robot)
    limits = resolve_limits(robot)
    rows = KinematicConstraints(path, limits["velocity"], limits["acceleration"])
    top = rows.mvc(np.array([0.0, 1.0]))
    law = time_optimal(rows, path, boundary=(fraction * top[0], fraction * top[1]))
    sample = law.sample(2.5e-4)                # a simulated servo's physics rate
    assert sample.t[-1] >= law.duration
    assert kinematic_violation(sample, robot.joint_names, robot.position_lower, robot.position_upper,
                               limits["velocity"] * (1 + 1e-6), limits["acceleration"] * (1 + 1e-6)) is None


def test_the_same_law_without_boundary_velocities_is_the_one_from_rest(cosine_path, cosine_rows):
    assert np.array_equal(time_optimal(cosine_rows, cosine_path, boundary=(0.0, 0.0)).sd,
                          time_optimal(cosine_rows, cosine_path).sd)


@pytest.mark.parametrize("boundary, fragment", [
    ((5.0, 0.0), "the start velocity 5 /s is more than the constraints allow at s = 0"),
    ((0.0, 5.0), "the end velocity 5 /s is more than the constraints allow at s = 1"),
])
def test_a_boundary_velocity_the_limits_cannot_keep_is_refused(cosine_path, cosine_rows, boundary, fragment):
    with pytest.raises(InfeasiblePath, match=fragment):
        time_optimal(cosine_rows, cosine_path, boundary=boundary)


def test_an_end_velocity_too_high_to_reach_is_refused(small_path):
    from topto.core.constraints import KinematicConstraints

    # High velocity limits, low accelerations: the end's speed is allowed there, but not reachable.
    rows = KinematicConstraints(small_path, [50.0, 50.0, 50.0], [1.0, 1.0, 1.0])
    top = float(rows.mvc(np.array([1.0]))[0])
    with pytest.raises(InfeasiblePath, match="cannot be reached within the constraints"):
        time_optimal(rows, small_path, boundary=(0.0, 0.9 * top))


def test_an_average_in_time_takes_no_law_with_moving_ends(cosine_path, cosine_rows):
    from topto.core.jerk import AveragedLaw
    from topto.core.topp import smoothed

    moving = time_optimal(cosine_rows, cosine_path, boundary=(0.5, 0.0))
    for average in (lambda: AveragedLaw.of(moving, 0.01), lambda: smoothed(moving, 0.01)):
        with pytest.raises(ValueError, match="starts and ends at rest"):
            average()


def test_an_average_in_time_takes_no_boundary_velocity(cosine_path, cosine_rows):
    with pytest.raises(ValueError, match="starts and ends at rest"):
        time_optimal(cosine_rows, cosine_path, jerk=np.full(6, 500.0), boundary=(0.5, 0.0))
    with pytest.raises(ValueError, match="finite and >= 0"):
        time_optimal(cosine_rows, cosine_path, boundary=(-0.1, 0.0))


@pytest.mark.parametrize("plant_class", [MujocoPlant, PybulletPlant], ids=["mujoco", "pybullet"])
def test_a_simulated_servo_starts_the_arm_moving_at_the_first_state(robot, cosine_path, cosine_rows, plant_class):
    law = time_optimal(cosine_rows, cosine_path, boundary=(0.6, 0.5))
    with plant_class(robot, mismatch="none") as plant:
        measured = plant.execute(law)
    # Started at rest, the servo would lag the 3 rad/s of joint 3 at once by several mrad.
    assert max(measured.info["tracking_error_max"]) < 2e-3
    velocity = np.diff(measured.q[:3], axis=0) / 1e-3
    np.testing.assert_allclose(velocity[0], law.sample(1e-3).qd[:2].mean(axis=0), atol=0.02)


class RestOnlyPlant(Plant):
    """Stands in for a real arm (at rest before and after every run): records what reaches it."""

    name = "rest-only"

    def __init__(self):
        self.received: list[Trajectory] = []

    def execute(self, trajectory: Trajectory) -> Measurement:
        self.received.append(trajectory)
        sample = trajectory.sample(self.control_period)
        return Measurement(sample.t, sample.q, np.zeros_like(sample.q))


def test_the_safety_gate_never_sends_a_moving_start_to_a_plant_that_starts_at_rest(robot, cosine_path, cosine_rows):
    inner = RestOnlyPlant()
    context = PlantContext(robot, 1e-3, 0, robot.effort, robot.velocity, PAPER_ACCELERATION)
    gate = wrap(inner, context)
    with pytest.raises(SafetyError, match="runs every trajectory from rest to rest"):
        gate.execute(time_optimal(cosine_rows, cosine_path, boundary=(0.5, 0.0)))
    gate.execute(time_optimal(cosine_rows, cosine_path))
    assert len(inner.received) == 1 and not inner.received[0].moving_ends


def test_plan_learns_a_law_that_starts_and_ends_moving(tmp_path):
    out = tmp_path / "run"
    result = runner.invoke(app, ["plan", "--path", "cosine", "--plant", "pinocchio", "--mismatch", "mild",
                                 "--start-velocity", "0.5", "--end-velocity", "0.4", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["boundary_velocity"] == [0.5, 0.4]
    assert summary["final"]["status"] == "violation-free"
    for run in sorted(os.listdir(out / "interactions")):
        rows = np.genfromtxt(out / "interactions" / run / "trajectory.csv", delimiter=",", names=True)
        assert rows["sd"][0] == 0.5 and rows["sd"][-1] == pytest.approx(0.4)
    # Resumed, it reads the same problem back (the boundary is part of the run's fingerprint).
    again = runner.invoke(app, ["plan", "--resume", str(out)])
    assert again.exit_code == 0, again.output
    # Exported, it ends at T exactly, at the end of the path, moving: the state handed over.
    exported = runner.invoke(app, ["export", str(out), "--format", "ros2-json", "-o", str(tmp_path / "move.json")])
    assert exported.exit_code == 0, exported.output
    assert "it starts at ṡ = 0.5 /s and ends at 0.4 /s" in exported.stderr
    points = json.loads((tmp_path / "move.json").read_text())["points"]
    final = summary["interactions"][-1]["T"]
    end = points[-1]["time_from_start"]
    assert end["sec"] + 1e-9 * end["nanosec"] == pytest.approx(final, abs=1e-9)
    assert min(abs(v) for v in points[0]["velocities"][:3]) > 0.1 and max(map(abs, points[-1]["velocities"])) > 0.1


@pytest.mark.parametrize("extra, fragments", [
    (["--start-velocity", "-0.5"], ["start velocity", "-0.5"]),
    (["--end-velocity", "5"], ["step 1, on the kinematic limits", "the end velocity 5 /s is more than"]),
    (["--start-velocity", "0.5", "--jerk-limit", "500,500,500,500,500,500"], ["--jerk-limit", "one program"]),
    (["--start-velocity", "0.5", "--update", "paper"], ["update 'paper'", "rest to rest"]),
    (["--start-velocity", "0.5", "--plant", "can-servo"], ["plant 'can-servo' runs every trajectory from rest"]),
    (["--end-velocity", "0.5", "--baseline", "toppra"], ["--baseline"]),
])
def test_a_boundary_velocity_plan_cannot_run_is_one_line(tmp_path, extra, fragments):
    out = tmp_path / "run"
    result = runner.invoke(app, ["plan", "--path", "cosine", "--plant", "pinocchio", "--out", str(out), *extra])
    one_line_error(result, *fragments, status=None)
    assert not out.exists() or not (out / "interactions").exists()


def test_a_law_that_misses_the_problems_boundary_velocities_is_refused(small_problem, small_path):
    from topto.core.errors import LearningError
    from topto.learners.base import LearnResult

    # A grid path that ends in a row above 0 on a problem from rest to rest: a learner's bug,
    # run on a simulated plant as a law that ends moving if nothing checked it.
    rows = np.ones(small_problem.grid.shape[0], np.int64)
    rows[0] = 0
    with pytest.raises(LearningError, match="not between the boundary velocities 0 and 0 /s"):
        LearnResult("buggy", rows, 1.0, "converged").trajectory(small_problem, small_path)
