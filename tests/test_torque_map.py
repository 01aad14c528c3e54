"""Step 2's torque map (``--update torque-map``) and the continuous solve it plans with."""

from __future__ import annotations

import json

import numpy as np
import pytest

from topto.app.plan import PlanConfig, plan, resume_config
from topto.core.constraints import KinematicConstraints
from topto.core.errors import ConfigError, Interrupted, LearningError
from topto.core.topp import row_excess, time_optimal
from topto.core.trajectory import Trajectory
from topto.learners.dp import DPLearner
from topto.plants.pinocchio_plant import PinocchioPlant
from topto.robots import PAPER_ACCELERATION
from topto.robots.robot import path_torque_terms
from topto.updates.torque_map import Samples, TorqueMap, TorqueMapUpdate

PAPER_TORQUE = np.array([104.0, 103.0, 35.0, 8.0, 6.5, 6.5])


# The continuous solve ---------------------------------------------------------------------------
def test_the_continuous_solve_beats_the_grid_and_keeps_every_limit_between_samples(robot, line_path, line_problem):
    kinematic = KinematicConstraints(line_path, robot.velocity, PAPER_ACCELERATION)
    grid = DPLearner().learn(line_problem).trajectory(line_problem, line_path)
    fine = time_optimal(kinematic, line_path)
    finer = time_optimal(kinematic, line_path, points=8001)
    assert fine.duration < 0.99 * grid.duration              # the grid's 500 ṡ rows cost > 1%
    assert abs(fine.duration / finer.duration - 1) < 5e-4    # converged in the number of points
    sample = fine.sample(1e-5)                               # 10 µs: between any plant's samples
    assert np.max(np.abs(sample.qdd) / PAPER_ACCELERATION) <= 1.0
    assert np.max(np.abs(sample.qd) / robot.velocity) <= 1.0
    assert row_excess(kinematic, fine, 33) <= 1.0


def test_the_continuous_solve_says_where_the_rows_leave_no_motion(robot, line_path):
    class Stuck(KinematicConstraints):
        """Test rows: rest only, for s in (0.4, 0.6)."""

        def rows(self, s):
            rows = super().rows(s)
            still = ((np.asarray(s) > 0.4) & (np.asarray(s) < 0.6))[:, None]
            return type(rows)(rows.a, rows.b, np.where(still, 0.0, rows.lower), np.where(still, 0.0, rows.upper))

    with pytest.raises(LearningError, match="no motion"):
        time_optimal(Stuck(line_path, robot.velocity, PAPER_ACCELERATION), line_path)


# The fit ------------------------------------------------------------------------------------------
def _measured(plant, trajectory):
    class Run:       # what the fit reads of a run
        pass
    run = Run()
    run.trajectory, run.measurement = trajectory, plant.execute(trajectory)
    return run


def test_two_runs_at_two_speeds_identify_the_map_model_free(robot, line_path):
    """Exact torques (Pinocchio plant: a 3 kg payload, friction): two speeds pin the map down, so
    the torques at a third speed are predicted within 1% of each limit — with no dynamic model."""
    kinematic = KinematicConstraints(line_path, robot.velocity, PAPER_ACCELERATION)
    fast = time_optimal(kinematic, line_path)
    plant = PinocchioPlant(robot, mismatch="payload", torque_limit=PAPER_TORQUE, velocity_limit=robot.velocity)
    runs = [_measured(plant, fast), _measured(plant, Trajectory(line_path, fast.s, 0.75 * fast.sd))]
    fit = TorqueMap(line_path, PAPER_TORQUE, knots=40).fit(Samples.of(runs))      # exact data: fine knots
    third = Trajectory(line_path, fast.s, 0.87 * fast.sd)
    measured = plant.execute(third)
    ref = third.at(measured.t)
    mean, std = fit.predict(ref.s, ref.sd, ref.sdd)
    assert np.max(np.abs(mean - measured.tau) / PAPER_TORQUE) < 0.01
    assert np.all(std.max(axis=0) < 0.02 * PAPER_TORQUE)
    # One run cannot tell a term that scales with speed from one that does not: the fit says so.
    alone = TorqueMap(line_path, PAPER_TORQUE, knots=40).fit(Samples.of(runs[:1]))
    zero = np.zeros(50)
    assert np.max(alone.predict(np.linspace(0, 1, 50), zero, zero)[1] / PAPER_TORQUE) > 0.05


def test_with_the_nominal_prior_a_plant_equal_to_the_model_is_its_model(robot, line_path):
    kinematic = KinematicConstraints(line_path, robot.velocity, PAPER_ACCELERATION)
    fast = time_optimal(kinematic, line_path)
    plant = PinocchioPlant(robot, mismatch="none", torque_limit=PAPER_TORQUE, velocity_limit=robot.velocity)
    data = robot.model.createData()

    def nominal(s):
        return path_torque_terms(robot.model, data, *line_path.derivatives(np.atleast_1d(s)))
    fit = TorqueMap(line_path, PAPER_TORQUE, nominal).fit(Samples.of([_measured(plant, fast)]))
    s = np.linspace(0, 1, 101)
    a, b, g = nominal(s)
    terms = fit.terms(s)
    assert np.max(np.abs(terms["c"] - g) / PAPER_TORQUE) < 2e-3
    assert np.max(np.abs(terms["a"] - a) / PAPER_TORQUE) < 2e-3


# The loop -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("prior", [pytest.param("nominal", marks=pytest.mark.slow), "none"])
def test_the_loop_converges_under_an_unmodelled_payload(tmp_path, prior):
    """MuJoCo, closed loop, 3 kg payload on the line: transition marking ran 300 runs without
    converging; the torque map is violation-free within 4 runs, never 5% over a limit after the first
    (issue 16's bar) and no run over a limit is worse than the run before."""
    result = plan(PlanConfig(path="line", plant="mujoco", mismatch="payload", update="torque-map",
                             update_options={"prior": prior}, max_interactions=8, out=str(tmp_path)))
    records = result.summary["interactions"]
    assert result.summary["final"]["status"] == "violation-free"
    assert len(records) <= 4, [r["T"] for r in records]
    worst = [max(r["max_torque_ratio"]) for r in records]
    assert max(worst[1:], default=0.0) <= 1.05, worst
    assert all(b <= max(a, 1.0) for a, b in zip(worst, worst[1:], strict=False)), worst
    # The final trajectory is the continuous solve on the learnt rows (not on the grid's columns).
    final = result.interactions[-1].trajectory
    assert final.s.size != result.problem.grid.n


@pytest.mark.slow
def test_a_resumed_torque_map_run_repeats_the_uninterrupted_one(tmp_path):
    """Cut after the first clean run, the resumed loop rebuilds the fitted plan from the runs on
    record and the improvement after the clean one, and runs what the uninterrupted loop ran."""
    config = dict(path="line", plant="mujoco", mismatch="default", update="torque-map", max_interactions=8)
    whole = plan(PlanConfig(out=str(tmp_path / "whole"), **config)).summary["interactions"]
    # Run 0 over a limit, run 1 fitted and clean, run 2 its improvement: the cut is between them.
    assert len(whole) >= 3 and whole[0]["violations"] > 0 and whole[1]["violations"] == 0

    def stop_after_second(record):
        if record["k"] == 1:
            raise KeyboardInterrupt
    cut = str(tmp_path / "cut")
    with pytest.raises(Interrupted):
        plan(PlanConfig(out=cut, **config), on_interaction=stop_after_second)
    resumed = plan(resume_config(cut), resume=True).summary["interactions"]
    assert [r["T"] for r in resumed] == [r["T"] for r in whole]
    assert [r["max_torque_ratio"] for r in resumed] == [r["max_torque_ratio"] for r in whole]


def test_a_path_gravity_alone_overloads_is_answered_within_two_runs(tmp_path):
    """Joint 2's limit below what holding the line still takes: no speed helps, and the loop says so."""
    torque = PAPER_TORQUE.copy()
    torque[1] = 30.0                  # holding the line with the payload takes ~40 N·m on joint 2
    with pytest.raises(LearningError, match=r"joint2 still at s = .* over its limit 30 N·m"):
        plan(PlanConfig(path="line", plant="pinocchio", mismatch="payload", update="torque-map",
                        torque=tuple(torque), torque_trip=10.0, max_interactions=20, out=str(tmp_path)))
    summary = json.load(open(tmp_path / "summary.json"))
    assert summary["final"]["status"] == "infeasible"
    assert len(summary["interactions"]) <= 2


def test_a_bad_torque_map_option_is_one_line():
    with pytest.raises(ConfigError, match="prior must be one of none, nominal"):
        TorqueMapUpdate(prior="urdf")
    with pytest.raises(ConfigError, match="confidence"):
        TorqueMapUpdate(confidence=-1)
