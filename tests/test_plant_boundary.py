"""No plant ever receives a trajectory over a kinematic limit (issue 7's bar), asserted
at the plant boundary: a guard (a test fake wrapping the real Pinocchio plant) checks
every setpoint it is sent, with its own arithmetic, before the plant runs it."""

from __future__ import annotations

import os
import types

import numpy as np
import pytest

from topto import hookimpl
from topto.app.plan import PlanConfig, plan
from topto.core.errors import ToptoError
from topto.plants.pinocchio_plant import PinocchioPlant
from topto.plugins import Registry

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

RECEIVED: list[dict] = []
#: A joint-space pick-and-place on the 7-axis iiwa (the paper's Cartesian paths leave its reach).
IIWA_PATH = os.path.join(os.path.dirname(__file__), "..", "examples", "paths", "iiwa_pick_place.csv")


class GuardedPlant(PinocchioPlant):
    """Test fake: the real Pinocchio plant, which first checks each setpoint it is sent."""

    name = "guarded"

    def __init__(self, robot, *, control_period=1e-3, seed=0, mismatch="none", torque_limit=None,
                 velocity_limit=None):
        super().__init__(robot, control_period=control_period, seed=seed, mismatch=mismatch,
                         torque_limit=torque_limit, velocity_limit=velocity_limit)
        self.velocity_limit = np.asarray(velocity_limit, float)

    def execute(self, trajectory):
        sample = trajectory.sample(self.control_period)       # exactly what the arm is commanded
        robot = self.robot
        worst = {
            "position": max(float(np.max(robot.position_lower - sample.q)),
                            float(np.max(sample.q - robot.position_upper))),
            "velocity": float(np.max(np.abs(sample.qd) / self.velocity_limit)),
            "acceleration": float(np.max(np.abs(sample.qdd) / GUARD["acceleration"])),
        }
        RECEIVED.append(worst)
        assert worst["position"] <= 0.0 and worst["velocity"] <= 1.0 and worst["acceleration"] <= 1.0, worst
        return super().execute(trajectory)


#: The acceleration limits of the case being run (the plant is not told them).
GUARD: dict = {}


@pytest.fixture(scope="module")
def registry():
    plugin = types.ModuleType("guard_test_plugin")
    plugin.register_plants = hookimpl(lambda register: register("guarded", GuardedPlant))
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "guard-test")
    return reg


def _run(registry, tmp_path, **fields):
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    config = PlanConfig(plant="guarded", mismatch="default", out=str(tmp_path), **fields)
    GUARD["acceleration"] = resolve_limits(load_robot(config.robot), config.velocity, config.acceleration,
                                           config.torque)["acceleration"]
    RECEIVED.clear()
    try:
        plan(config, registry=registry)
    except ToptoError:
        pass                         # a refusal or a loop that gave up: nothing unsafe was sent either way
    return list(RECEIVED)


@pytest.mark.parametrize("path, learner, extra", [
    ("line", "topto-sarsa", {"baselines": ["ni", "toppra"]}),
    ("cosine", "topto-sarsa", {"verify": 2}),
    ("cosine", "sarsa", {"grid": (80, 100)}),
    (IIWA_PATH, "dp", {"robot": "iiwa"}),
])
def test_every_trajectory_a_plant_receives_is_within_the_kinematic_limits(registry, tmp_path, path, learner,
                                                                           extra):
    fields = {"path": path, "learner": learner, **extra}
    received = _run(registry, tmp_path, **fields)
    assert received, "the plant was never run"
    # The learnt trajectories ride the limits: the check is tight, not vacuous.
    assert max(max(r["velocity"], r["acceleration"]) for r in received) > 0.9


@pytest.mark.slow
@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(velocity=st.floats(0.05, 3.0), acceleration=st.floats(0.05, 3.0), n=st.integers(12, 60),
       m=st.integers(12, 60), learner=st.sampled_from(["dp", "topto-sarsa"]),
       path=st.sampled_from(["line", "cosine"]))
def test_random_limits_and_grids_never_send_anything_over_a_limit(registry, tmp_path_factory, velocity,
                                                                   acceleration, n, m, learner, path):
    """Limits scaled from the defaults and coarse grids, where sampling between grid
    columns is most likely to cross a limit."""
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    limits = resolve_limits(load_robot("topto6"))
    received = _run(registry, tmp_path_factory.mktemp("case"), path=path, learner=learner, grid=(n, m),
         velocity=list(limits["velocity"] * velocity), acceleration=list(limits["acceleration"] * acceleration),
         max_interactions=3)
    # The learnt trajectories are within the limits by construction, so the gate never had to refuse.
    assert received


@pytest.mark.slow
def test_a_dense_cam_export_is_planned_within_the_limits_at_every_instant(tmp_path):
    """A smooth 5000-waypoint joint path, 6 decimals as a CAM export writes it: the curvature of
    its spline oscillates inside grid segments, and the learnt trajectory stays within the
    limits sampled at 10 µs (it passed the acceleration limit by 7.5% between samples before)."""
    import math

    from topto.core.constraints import KinematicConstraints
    from topto.core.problem import build_problem
    from topto.learners.dp import DPLearner
    from topto.paths.joint_file import joint_path
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    rows = ["joint1,joint2,joint3,joint4,joint5,joint6"]
    for k in range(5000):
        t = k / 4999
        rows.append(",".join(f"{v:.6f}" for v in (0.5 * math.sin(2 * math.pi * t), 0.3 * t, 0.2 * t, 0.0, 0.4 * t,
                                                   0.0)))
    file = tmp_path / "cam.csv"
    file.write_text("\n".join(rows) + "\n")
    robot = load_robot("topto6")
    limits = resolve_limits(robot)
    path = joint_path(robot, file=str(file))
    problem = build_problem(KinematicConstraints(path, limits["velocity"], limits["acceleration"]),
                            *path.default_grid)
    sample = DPLearner().learn(problem).trajectory(problem, path).sample(1e-5)
    assert np.max(np.abs(sample.qdd) / limits["acceleration"]) <= 1.0
    assert np.max(np.abs(sample.qd) / limits["velocity"]) <= 1.0
    # The continuous solve (torque-map's plans, the refinement, the oracles) too: its 2001
    # points missed a 3.6× excess between them, and the gate refused the loop's third run.
    from topto.core.topp import time_optimal

    law = time_optimal(KinematicConstraints(path, limits["velocity"], limits["acceleration"]), path)
    sample = law.sample(1e-5)
    assert np.max(np.abs(sample.qdd) / limits["acceleration"]) <= 1.0
    assert np.max(np.abs(sample.qd) / limits["velocity"]) <= 1.0
    assert law.duration < 1.2          # slowed where the curvature turns, not all along (1.68 s)


def test_the_gate_checks_a_closed_loop_servo_at_its_physics_rate():
    from topto.plants.context import PlantContext
    from topto.plants.mismatch import load_profile
    from topto.plants.mujoco_plant import MujocoPlant
    from topto.plants.wrappers import wrap
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    robot = load_robot("topto6")
    limits = resolve_limits(robot)
    context = PlantContext(robot, 1e-3, 0, limits["torque"], limits["velocity"], limits["acceleration"],
                           load_profile("none"))
    with wrap(MujocoPlant.from_context(context), context) as closed:
        assert closed.period == pytest.approx(2.5e-4)          # 4 physics steps per control period
    with wrap(MujocoPlant.from_context(context, tracking="ideal"), context) as ideal:
        assert ideal.period == pytest.approx(1e-3)
