"""Model-based baselines: torque rows from the model, within limits under it, toppra ≈ dp, in plan."""

from __future__ import annotations

import json

import numpy as np
import pytest

from topto.baselines import TorqueConstraints, run_baseline
from topto.baselines.model import model_peaks
from topto.core.errors import ConfigError
from topto.core.safety import check_before_execution
from topto.robots.limits import resolve_limits

pytest.importorskip("toppra", reason="the toppra package is not installed")


@pytest.fixture(scope="module")
def limits(robot):
    return resolve_limits(robot)


def test_torque_rows_are_the_inverse_dynamics(robot, cosine_path, limits):
    """a s̈ + b ṡ² + c equals RNEA (rotor inertia and Coulomb included) at random states."""
    coulomb = np.array([2.0, 2.0, 0.7, 0.16, 0.13, 0.13])
    constraints = TorqueConstraints(cosine_path, limits["velocity"], limits["acceleration"], model=robot.model,
                                    torque=limits["torque"], coulomb=coulomb)
    rng = np.random.default_rng(0)
    s = rng.uniform(0, 1, 20)
    sd, sdd = rng.uniform(0.1, 2.0, 20), rng.uniform(-5, 5, 20)
    a, b, c = constraints.torque_terms(s)
    q, dq, ddq = cosine_path.derivatives(s)
    qd, qdd = dq * sd[:, None], dq * sdd[:, None] + ddq * (sd ** 2)[:, None]
    expected = robot.inverse_dynamics(q, qd, qdd) + coulomb * np.sign(qd)
    assert np.allclose(a * sdd[:, None] + b * (sd ** 2)[:, None] + c, expected, atol=1e-9)


@pytest.mark.parametrize("name", ["ni", "toppra", "copp", "dp-torque"])
@pytest.mark.parametrize("which", ["line", "cosine"])
def test_baselines_keep_every_limit_of_the_model_they_were_given(robot, line_path, cosine_path, limits,
                                                                  name, which):
    path, grid = (line_path, (350, 500)) if which == "line" else (cosine_path, (550, 500))
    result = run_baseline(name, path, limits, robot.model, grid)
    assert np.all(result.model_peak_ratio <= 1.0 + 1e-9)
    assert np.all(model_peaks(result.trajectory, robot.model, limits["torque"], period=2e-4) <= 1.0 + 1e-6)
    check_before_execution(result.trajectory.sample(2e-4), robot, limits)      # kinematic limits too
    assert result.model_peak_ratio.max() > 0.98              # and they use the torque they were given


def test_toppra_and_dp_agree_within_1_percent_on_the_same_model_and_grid(robot, line_path, limits):
    """On the line's 350 columns with 2000 ṡ rows; at the paper's 500 rows dp's ṡ resolution
    costs it 1.7% (0.6450 s against toppra's 0.6343 s)."""
    dp = run_baseline("dp-torque", line_path, limits, robot.model, (350, 2000))
    tp = run_baseline("toppra", line_path, limits, robot.model, (350, 2000))
    assert abs(dp.trajectory.duration / tp.trajectory.duration - 1) < 0.01


@pytest.mark.parametrize("which", ["line", "cosine"])
def test_copp_and_toppra_plan_the_same_time_law(robot, line_path, cosine_path, limits, which):
    """Two reachability solvers of the same second-order problem on the same columns: the same ṡ,
    so the same T, within 1e-4 (0.6312 s on the line, 0.9175 s on the cosine)."""
    path, n = (line_path, 350) if which == "line" else (cosine_path, 550)
    copp = run_baseline("copp", path, limits, robot.model, (n, 500))
    tp = run_baseline("toppra", path, limits, robot.model, (n, 500))
    assert abs(copp.trajectory.duration / tp.trajectory.duration - 1) < 1e-4
    assert np.allclose(copp.trajectory.sd, tp.trajectory.sd, rtol=1e-3, atol=1e-6)


def test_holding_still_over_a_torque_limit_is_a_one_line_error(robot, line_path, limits):
    weak = dict(limits, torque=np.array([104, 5.0, 35, 8, 6.5, 6.5]))
    with pytest.raises(ConfigError, match=r"joint2 needs .* N·m to hold the path still .* over its torque limit 5"):
        run_baseline("dp-torque", line_path, weak, robot.model, (50, 50))


@pytest.mark.slow
def test_plan_reports_baselines_run_on_the_plant(tmp_path):
    """The paper's finding on MuJoCo with the default mismatch: toppra on the nominal model
    exceeds the measured limits; topto's final trajectory does not, and is within 1% of the
    verified oracle (the continuous optimum on the plant's own dynamics, derated until clean)."""
    from typer.testing import CliRunner

    from topto.app.cli import app

    result = CliRunner().invoke(app, ["plan", "--plant", "mujoco", "--path", "line", "--learner", "dp", "--baseline",
                                      "ni,toppra,dp-torque,oracle,oracle-verified", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["baselines"]) == {"ni", "toppra", "dp-torque", "oracle", "oracle-verified"}
    ni = summary["baselines"]["ni"]
    assert ni["executed"] and ni["violations"] > 0 and max(ni["max_torque_ratio"]) > 1.0
    oracle, verified = summary["baselines"]["oracle"], summary["baselines"]["oracle-verified"]
    # The continuous optimum on the true dynamics goes over on the plant (its servo); derated, it does not.
    assert oracle["violations"] > 0 and verified["violations"] == 0 and verified["T"] > oracle["T"]
    assert verified["verify_runs"] >= 2 and min(verified["torque_derating"]) < 1.0
    assert summary["final"]["T_over_oracle"] == pytest.approx(summary["final"]["T"] / verified["T"])
    assert summary["final"]["T_over_oracle"] <= 1.01 and "T / T_oracle" in result.stdout
    toppra = summary["baselines"]["toppra"]
    assert toppra["executed"] and toppra["violations"] > 0 and max(toppra["max_torque_ratio"]) > 1.0
    assert max(toppra["model_peak_ratio"]) <= 1.0 and toppra["plan_s"] > 0
    assert summary["final"]["status"] == "violation-free"
    assert "model-based baselines" in result.stdout


def test_an_unknown_baseline_is_refused_before_any_work(tmp_path):
    from typer.testing import CliRunner

    from topto.app.cli import app

    result = CliRunner().invoke(app, ["plan", "--baseline", "ni-like,toppra", "--out", str(tmp_path)])
    known = "ni, toppra, copp, copp-jerk, dp-torque, oracle, oracle-verified, oracle-grid"
    assert result.exit_code == 2 and f"unknown baseline ni-like (known: {known})" in result.stderr


def test_the_oracle_keeps_the_true_limits_with_viscous_friction(robot, line_path, limits):
    """The plant's own dynamics with 5% viscous and 5% Coulomb friction (the `friction`
    profile): the oracle's trajectory keeps |τ_true + bias| ≤ τ_max at every 0.1 ms sample —
    the viscous term, not linear in ṡ², is bounded conservatively and tightly."""
    from topto.plants.pinocchio_plant import PinocchioPlant
    from topto.robots.robot import inverse_dynamics

    with PinocchioPlant(robot, mismatch="friction", torque_limit=limits["torque"]) as plant:
        dynamics = plant.true_dynamics()
    result = run_baseline("oracle", line_path, limits, robot.model, (350, 500), dynamics=dynamics)
    ref = result.trajectory.sample(1e-4)
    tau = inverse_dynamics(dynamics["model"], dynamics["model"].createData(), ref.q, ref.qd, ref.qdd)
    tau = tau + dynamics["coulomb"] * np.sign(ref.qd) + dynamics["viscous"] * ref.qd + dynamics["bias"]
    ratio = np.max(np.abs(tau), axis=0) / limits["torque"]
    assert np.all(ratio <= 1.0 + 1e-6) and ratio.max() > 0.99, ratio
    # Slower than without friction, as it must be; faster than the grid oracle (no ṡ rows).
    zero = np.zeros(6)
    frictionless = run_baseline("oracle", line_path, limits, robot.model, (350, 500),
                                dynamics={**dynamics, "coulomb": zero, "viscous": zero, "bias": zero})
    assert result.trajectory.duration > frictionless.trajectory.duration
    grid = run_baseline("oracle-grid", line_path, limits, robot.model, (350, 500), dynamics=dynamics)
    assert result.trajectory.duration < grid.trajectory.duration


def test_the_grid_oracle_is_never_slower_than_the_grid_learned_trajectory(tmp_path):
    """On the Pinocchio plant (exact tracking) with joint 2 limited to 101 N·m, the final trajectory
    marked by ``transition`` is measured within the limits; the grid oracle, planned on the same
    grid with the plant's own dynamics, is at most one grid step slower (here: faster)."""
    from topto.app.plan import PlanConfig, plan

    result = plan(PlanConfig(path="line", plant="pinocchio", learner="dp", torque=[104, 101, 35, 8, 6.5, 6.5],
                             mismatch="mild", update="transition",
                             baselines=["oracle-grid", "oracle-verified"], out=str(tmp_path), max_interactions=50))
    final, oracle = result.summary["final"], result.summary["baselines"]["oracle-grid"]
    assert final["status"] == "violation-free" and oracle["model"] == "the plant's own"
    step = result.problem.grid.sd[1] / result.problem.grid.sd[-1]      # one ṡ row, relative
    assert oracle["T"] <= final["T"] * (1 + step)
    verified = result.summary["baselines"]["oracle-verified"]
    assert final["T_over_oracle"] == pytest.approx(final["T"] / verified["T"])
    assert 1.0 <= final["T_over_oracle"] <= 1.03


def test_a_real_plant_has_no_oracle(robot, line_path, limits):
    with pytest.raises(ConfigError, match="the oracle needs the plant's own dynamics"):
        run_baseline("oracle", line_path, limits, robot.model, (50, 50), dynamics=None)


def test_friction_and_bias_bounds_hold_at_every_state_they_allow(robot, cosine_path, limits):
    """Every (s, ṡ², s̈) the rows allow keeps the true torque — viscous v·ṡ of either sign,
    Coulomb and a sensor bias included — within the limits, for ṡ² anywhere in [0, X]."""
    viscous = np.array([3.0, 3.0, 1.0, 0.3, 0.2, 0.2])
    coulomb = np.array([2.0, 2.0, 0.7, 0.16, 0.13, 0.13])
    bias = np.array([1.0, -1.5, 0.4, -0.05, 0.03, -0.03])
    top = 3.0
    rng = np.random.default_rng(1)
    for ref in (lambda s: np.full_like(s, 1.5), lambda s: 0.5 + np.sin(6 * s) ** 2):
        constraints = TorqueConstraints(cosine_path, limits["velocity"], limits["acceleration"],
                                        model=robot.model, torque=limits["torque"], coulomb=coulomb,
                                        viscous=viscous, bias=bias, sd_ref=ref, sd_top=top)
        s = rng.uniform(0, 1, 3000)
        sd = rng.uniform(0, top, 3000)          # many states on either side of the tangent point
        lo, hi = constraints.accel_bounds(s, sd)
        ok = lo <= hi
        assert ok.sum() > 40          # states under the MVC
        a, b, c = constraints.torque_terms(s[ok])          # c: gravity + Coulomb (no bias)
        dq = cosine_path.dq(s[ok])
        for sdd in (lo[ok], hi[ok]):
            tau = a * sdd[:, None] + b * (sd[ok] ** 2)[:, None] + c + viscous * dq * sd[ok][:, None] + bias
            assert np.all(np.abs(tau) <= limits["torque"] * (1 + 1e-9))


@pytest.mark.parametrize("margin", [0.0, 0.05])
def test_oracle_verified_derates_only_the_joints_judged_over(margin):
    """Test fake (a plant whose peaks scale with the derating, no simulator needed): the joint
    over its limit is derated by its peak, judged as the loop judges (``--torque-margin``);
    a joint far below is left alone; the second run is clean."""
    from types import SimpleNamespace

    from topto.app.baseline_runs import _derated_until_clean

    base = np.array([1.12, 0.97, 0.5])

    def judgement(peaks):
        ratio = np.vstack([peaks, 0.5 * peaks])
        over = np.any(ratio > 1.0 - margin, axis=1)
        return SimpleNamespace(ratio=ratio, over=over, count=int(over.sum()), peak_ratio=ratio.max(axis=0))

    planned = {"factor": np.ones(3)}

    def plan(factor):
        planned["factor"] = factor
        return SimpleNamespace(duration=1.0)

    def judged(trajectory):
        return None, judgement(base * planned["factor"])

    _, _, violations, record = _derated_until_clean(plan, judged, SimpleNamespace(duration=1.0), None,
                                                     judgement(base), margin)
    factor = np.array(record["torque_derating"])
    assert violations.count == 0 and record["verify_runs"] == 2
    assert factor[0] < 1.0 / 1.12 and factor[2] == 1.0
    assert (factor[1] < 1.0) == (0.97 > 1.0 - margin)


def test_copp_runs_on_the_plant_beside_topto(tmp_path):
    """`--baseline copp` planned on the nominal model, run on the plant after the loop, reported
    like toppra, and drawn as a column of torques.png."""
    from typer.testing import CliRunner

    from topto.app.cli import app

    result = CliRunner().invoke(app, ["plan", "--plant", "pinocchio", "--path", "line", "--learner", "dp",
                                      "--grid", "120x80", "--max-interactions", "3", "--baseline", "copp",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    copp = json.loads((tmp_path / "summary.json").read_text())["baselines"]["copp"]
    assert copp["executed"] and copp["plan_s"] > 0 and max(copp["model_peak_ratio"]) <= 1.0
    # pinocchio's default mismatch: the nominal model's plan goes over on the plant.
    assert copp["violations"] > 0 and max(copp["max_torque_ratio"]) > 1.0
    assert (tmp_path / "baselines" / "copp" / "measurement.csv").is_file()
    assert "copp" in result.stdout
