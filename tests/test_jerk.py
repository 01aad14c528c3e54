"""Jerk limits: the averaged time law, its planning, the safety gate's check and ``--jerk-limit``."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import one_line_error
from typer.testing import CliRunner

from topto.app.cli import app
from topto.core.constraints import KinematicConstraints
from topto.core.jerk import AveragedLaw, clip_peaks, end_window, jerk_limited, jerk_of, jerk_ratio
from topto.core.problem import build_problem
from topto.core.safety import SafetyError, check_before_execution
from topto.core.topp import time_optimal
from topto.learners.topto_sarsa_plus import ToptoSarsaPlusLearner
from topto.paths.joint_file import joint_path
from topto.robots import PAPER_ACCELERATION
from topto.runs.checkpoint import load_learned, save_learned

runner = CliRunner()
EXAMPLES = os.path.join(os.path.dirname(__file__), os.pardir, "examples", "paths")
#: Every joint from rest to its full acceleration in 10 ms (the benchmark's level, docs/jerk.md).
JERK = 100.0 * np.asarray(PAPER_ACCELERATION)


@pytest.fixture(scope="module")
def pick_path(robot):
    return joint_path(robot, os.path.join(EXAMPLES, "topto6_pick_place.csv"))


@pytest.fixture(scope="module", params=["line", "cosine", "pick"])
def case(request, robot, line_path, cosine_path, pick_path):
    path = {"line": line_path, "cosine": cosine_path, "pick": pick_path}[request.param]
    kinematic = KinematicConstraints(path, robot.velocity, PAPER_ACCELERATION)
    return request.param, path, kinematic, time_optimal(kinematic, path)


def test_an_averaged_law_is_exact_at_any_time(case):
    """s_W, ṡ_W and s̈_W are the running mean of s and its derivatives: from rest with s̈ = 0, at rest
    at the end after T + W, ṡ and s̈ the derivatives of s, s̈ continuous with |s⃛| ≤ Δs̈ / W."""
    _, _, _, plan = case
    window = 0.01
    law = AveragedLaw.of(plan, window)
    assert law.duration == pytest.approx(plan.duration + window, abs=1e-12)
    h = 1e-5
    sample = law.at(np.arange(int(law.duration / h) + 3) * h)
    assert sample.s[0] == 0.0 and sample.sd[0] == 0.0 and sample.sdd[0] == 0.0
    assert sample.s[-1] == 1.0 and sample.sd[-1] == 0.0 and sample.sdd[-1] == 0.0
    assert np.all(np.diff(sample.s) >= -1e-15)
    np.testing.assert_allclose(np.gradient(sample.s, h)[1:-1], sample.sd[1:-1], atol=2e-6 * sample.sd.max())
    np.testing.assert_allclose(np.gradient(sample.sd, h)[1:-1], sample.sdd[1:-1], atol=1e-3 * np.abs(sample.sdd).max())
    spread = plan.segment_sdd.max() - min(plan.segment_sdd.min(), 0.0)
    assert np.max(np.abs(np.diff(sample.sdd))) <= spread / window * h * (1 + 1e-6)


def test_a_jerk_limited_solve_keeps_every_limit_at_every_period_and_costs_under_3_percent(case):
    """Finite differences of the sampled q̈ (from rest before the first sample) within the jerk
    limits at 0.1, 0.5, 1 and 4 ms, velocity and acceleration within theirs at 1 ms, and T within 3%
    of the law without a jerk limit."""
    name, path, kinematic, plan = case
    law = time_optimal(kinematic, path, jerk=JERK)
    assert isinstance(law, AveragedLaw)
    for period in (1e-5, 1e-4, 2e-4, 1.25e-4, 5e-4, 1e-3, 4e-3):
        assert jerk_ratio(law, JERK, period) <= 1.0, (name, period)
        # Between the planning's own check points too (a servo reads its reference at 1/substeps).
        sample = law.sample(period)
        assert np.max(np.abs(sample.qd) / kinematic.velocity) <= 1.0, (name, period)
        assert np.max(np.abs(sample.qdd) / kinematic.acceleration) <= 1.0, (name, period)
    assert law.duration <= 1.03 * plan.duration, (name, law.duration / plan.duration)
    # The unaveraged law jumps in q̈: 10× over on the first sample at 1 kHz.
    assert jerk_ratio(plan, JERK, 1e-3) > 5.0


def test_a_held_peak_needs_half_the_window(robot, pick_path):
    """pick-and-place's two reversals of s̈ at its peaks of ṡ need 19 ms of averaging; held flat for
    the start's window, they need about that window and the law is under a millisecond slower."""
    kinematic = KinematicConstraints(pick_path, robot.velocity, PAPER_ACCELERATION)
    plan = time_optimal(kinematic, pick_path)
    window = end_window(plan, JERK)
    held = clip_peaks(plan, window, JERK)
    assert held is not plan and held.s.size == plan.s.size + 4
    assert 0.0 < held.duration - plan.duration < 1e-3
    assert jerk_ratio(AveragedLaw.of(plan, window), JERK) > 1.5
    assert jerk_ratio(AveragedLaw.of(held, window), JERK) < 1.2


def test_a_grid_law_is_run_averaged_within_the_jerk_limits(robot, line_path, tmp_path):
    """Step 1's grid law: LearnResult.jerk_limited averages it (once: a second call keeps it), its T
    is the averaged law's, and a checkpoint keeps the window (resume runs the same law)."""
    kinematic = KinematicConstraints(line_path, robot.velocity, PAPER_ACCELERATION)
    problem = build_problem(kinematic, 350, 500)
    learned = ToptoSarsaPlusLearner().learn(problem)
    limited = learned.jerk_limited(problem, line_path, JERK, kinematic)
    law = limited.trajectory(problem, line_path)
    assert isinstance(law, AveragedLaw) and limited.window > 0.0
    assert limited.T == pytest.approx(law.duration) and law.duration < 1.03 * learned.T
    for period in (1e-5, 2e-4, 1e-3):
        assert jerk_ratio(law, JERK, period) <= 1.0
        assert np.max(np.abs(law.sample(period).qdd) / kinematic.acceleration) <= 1.0
    assert law.s.size == problem.grid.n          # a grid law keeps its columns (marking maps to them)
    assert limited.jerk_limited(problem, line_path, JERK, kinematic) is limited
    assert learned.jerk_limited(problem, line_path, None, kinematic) is learned
    file = str(tmp_path / "learned.npz")
    save_learned(file, limited, "f" * 64, keep_state=False)
    back = load_learned(file, "f" * 64, ToptoSarsaPlusLearner())
    assert back.window == limited.window
    again = back.trajectory(problem, line_path)
    np.testing.assert_array_equal(again.sample(1e-3).q, law.sample(1e-3).q)


def test_the_safety_gate_refuses_a_trajectory_over_a_jerk_limit(robot, line_path):
    kinematic = KinematicConstraints(line_path, robot.velocity, PAPER_ACCELERATION)
    plan = time_optimal(kinematic, line_path)
    limits = {"velocity": robot.velocity, "acceleration": np.asarray(PAPER_ACCELERATION), "jerk": JERK}
    refused = r"not sent to the plant: joint\d jerk .* rad/s³ at t = .* s is outside its limit ±"
    with pytest.raises(SafetyError, match=refused):
        check_before_execution(plan.sample(1e-3), robot, limits)
    check_before_execution(jerk_limited(plan, JERK, kinematic).sample(1e-3), robot, limits)
    check_before_execution(plan.sample(1e-3), robot, {**limits, "jerk": None})     # no jerk limit: no check


def test_jerk_of_counts_the_jump_from_rest(robot, line_path):
    """The first sample's q̈ is a jump from the rest before it (a law starting with q̈ ≠ 0)."""
    kinematic = KinematicConstraints(line_path, robot.velocity, PAPER_ACCELERATION)
    sample = time_optimal(kinematic, line_path).sample(1e-3)
    np.testing.assert_allclose(jerk_of(sample)[0], sample.qdd[0] / 1e-3)


def _jerk_at_samples(run_dir: str, k: int) -> np.ndarray:
    """|q⃛| / J of a run's trajectory file (1 ms), from rest, largest per joint."""
    data = np.genfromtxt(os.path.join(run_dir, "interactions", f"{k:03d}", "trajectory.csv"), delimiter=",",
                         names=True)
    t = data["t"]
    qdd = np.column_stack([data[f"qdd_joint{j}"] for j in range(1, 7)])
    jerk = np.diff(np.vstack([np.zeros((1, 6)), qdd]), axis=0) / (t[1] - t[0])
    return np.max(np.abs(jerk), axis=0) / JERK


def test_plan_with_a_jerk_limit_runs_within_it_end_to_end(tmp_path):
    out = tmp_path / "run"
    result = runner.invoke(app, ["plan", "--plant", "pinocchio", "--path", "line", "--no-figures", "--out", str(out),
                                 "--max-interactions", "3", "--jerk-limit", ",".join(f"{v:g}" for v in JERK)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["limits"]["jerk"] == pytest.approx(list(JERK))
    assert summary["final"]["status"] == "violation-free"
    for record in summary["interactions"]:
        assert np.all(_jerk_at_samples(str(out), record["k"]) <= 1.0 + 1e-9), record["k"]
    # The export rebuilds the averaged law and checks the jerk limit at its own rate.
    exported = runner.invoke(app, ["export", str(out), "--format", "csv", "--rate", "250",
                                   "-o", str(tmp_path / "t.csv")])
    assert exported.exit_code == 0, exported.output
    summary["limits"]["jerk"] = [1.0] * 6
    (out / "summary.json").write_text(json.dumps(summary))
    refused = runner.invoke(app, ["export", str(out), "--format", "csv", "-o", str(tmp_path / "u.csv")])
    one_line_error(refused, "not exported", "jerk", status=None)
    assert not (tmp_path / "u.csv").exists()


@pytest.mark.parametrize("value, fragment", [
    ("1,2", "jerk limits have 2 values, the robot has 6 joints"),
    ("0,1,1,1,1,1", "jerk limit of joint 1 is 0 rad/s³"),
    ("a,b", "--jerk-limit"),
])
def test_a_bad_jerk_limit_is_one_line(tmp_path, value, fragment):
    result = runner.invoke(app, ["plan", "--plant", "pinocchio", "--path", "line", "--no-figures",
                                 "--out", str(tmp_path / "run"), "--jerk-limit", value])
    one_line_error(result, fragment, status=None)


def test_a_limits_file_gives_jerk_for_every_joint_or_none(tmp_path, robot):
    from topto.app.limits_file import limits_for_robot

    every = tmp_path / "every.toml"
    every.write_text("".join(f"[{j}]\njerk = {v:g}\n" for j, v in zip(robot.joint_names, JERK, strict=True)))
    assert limits_for_robot(str(every), robot)["jerk"] == pytest.approx(list(JERK))
    some = tmp_path / "some.toml"
    some.write_text("".join(f"[{j}]\n" + ("jerk = 100\n" if k == 0 else "velocity = 1\n")
                            for k, j in enumerate(robot.joint_names)))
    from topto.core.errors import ConfigError

    with pytest.raises(ConfigError, match="jerk limits for some joints only .* jerk has no default"):
        limits_for_robot(str(some), robot)
