"""``topto plan`` end to end through Typer's runner, and every bad input answered in one line."""

from __future__ import annotations

import csv
import json
import os
import shutil
import sys

import numpy as np
import pytest
from conftest import one_line_error
from typer.testing import CliRunner

from topto.app.cli import app

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")

runner = CliRunner()


def _plan(*args):
    """``topto plan`` for step-1 tests: one run on the plant unless the test asks for more,
    no figures (tests/test_figures.py draws them)."""
    extra = [] if "--max-interactions" in args else ["--max-interactions", "1"]
    return runner.invoke(app, ["plan", *args, *extra, "--no-figures"])


@pytest.fixture(scope="module")
def line_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "line"
    result = _plan("--plant", "pinocchio", "--mismatch", "none", "--path", "line", "--learner", "dp",
                   "--out", str(out), "--json")
    assert result.exit_code == 0, result.output
    return out, json.loads(result.stdout)


def test_plan_writes_the_run_directory(line_run, robot):
    out, summary = line_run
    assert json.loads((out / "summary.json").read_text()) == summary
    for key in ("robot", "path", "plant", "learner", "grid", "seed", "limits", "step1"):
        assert key in summary
    assert summary["grid"] == [350, 500]
    assert set(summary["limits"]) == {"velocity", "acceleration", "torque"}
    assert summary["limits"]["acceleration"] == [50, 42, 70, 80, 80, 80]
    for key in ("T", "episodes", "learn_s", "first_success_episode", "first_success_s"):
        assert key in summary["step1"]
    names = robot.joint_names
    with open(out / "path.csv") as fh:
        header = next(csv.reader(fh))
    assert header == ["s", *(f"q_{j}" for j in names), *(f"dq_{j}" for j in names),
                      *(f"ddq_{j}" for j in names)]
    with open(out / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    assert header == ["t", "s", "sd", "sdd", *(f"q_{j}" for j in names),
                      *(f"qd_{j}" for j in names), *(f"qdd_{j}" for j in names)]
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert np.allclose(np.diff(traj[:, 0]), 1e-3)
    assert traj[-1, 0] >= summary["step1"]["T"] > traj[-2, 0]
    path = np.loadtxt(out / "path.csv", delimiter=",", skiprows=1)
    assert path.shape == (350, 1 + 3 * 6)


def test_plan_reports_the_plant_torques(line_run, robot):
    out, summary = line_run
    ex = summary["step1"]["execution"]
    meas = np.loadtxt(out / "measurement_step1.csv", delimiter=",", skiprows=1)
    tau = meas[:, 1 + 6:]
    # The Pinocchio plant measures the model's inverse dynamics along the reference.
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    q, qd, qdd = traj[:, 4:10], traj[:, 10:16], traj[:, 16:22]
    k = len(q) // 2
    assert np.allclose(tau[k], robot.inverse_dynamics(q[k], qd[k], qdd[k])[0], atol=1e-6)
    ratio = np.abs(tau).max(axis=0) / np.array(summary["limits"]["torque"])
    assert np.allclose(ratio, ex["peak_torque_ratio"], rtol=1e-6)


def test_table_output(tmp_path):
    result = _plan("--path", "cosine", "--learner", "dp", "--grid", "120x80", "--out", str(tmp_path / "c"))
    assert result.exit_code == 0, result.output
    assert "trajectory time T" in result.stdout and "joint6" in result.stdout


def test_joint_path_file(tmp_path, robot):
    file = tmp_path / "wp.csv"
    file.write_text("\n".join(",".join(f"{0.3 * k * s:.3f}" for k in range(1, 7)) for s in (0, 0.5, 1)))
    result = _plan("--path", str(file), "--learner", "dp", "--grid", "100x80", "--out", str(tmp_path / "j"), "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["path"] == "joint"


def _one_line_error(result, *fragments):
    one_line_error(result, *fragments, status=None)


def test_unknown_plugin_names(tmp_path):
    _one_line_error(_plan("--learner", "topto-sars", "--out", str(tmp_path)), "did you mean 'topto-sarsa'")
    _one_line_error(_plan("--plant", "pinochio", "--out", str(tmp_path)), "did you mean 'pinocchio'")
    _one_line_error(_plan("--path", "cosin", "--out", str(tmp_path)), "did you mean 'cosine'")
    _one_line_error(_plan("--robot", "iiwaa", "--out", str(tmp_path)), "did you mean 'iiwa'")


def test_bad_path_files(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,0,0,0,0\n0.1,nan,0,0,0,0\n")
    _one_line_error(_plan("--path", str(bad)), "NaN")
    _one_line_error(_plan("--path", str(tmp_path / "missing.csv")), "not found")
    bad.write_text("garbage\n\x00\x01")
    _one_line_error(_plan("--path", str(bad)), "bad.csv")


def test_unreachable_path(tmp_path):
    # A topto6 scaled to 40% cannot reach the paper's line.
    import re

    from topto.robots import bundled_urdf

    text = open(bundled_urdf("topto6.urdf")).read()
    small = re.sub(r'(<joint[^>]*>\s*<parent[^>]*/>\s*<child[^>]*/>\s*<origin xyz=")([^"]+)"',
                   lambda m: m.group(1) + " ".join(f"{0.4 * float(v):g}" for v in m.group(2).split()) + '"',
                   text)
    assert small != text
    urdf = tmp_path / "small6.urdf"
    urdf.write_text(small)
    _one_line_error(_plan("--robot", str(urdf), "--out", str(tmp_path / "u")), "unreachable", "s=", "mm")


def test_bad_limits_and_grids(tmp_path):
    _one_line_error(_plan("--acc-limit", "50,42,70"), "acceleration limits have 3 values")
    _one_line_error(_plan("--torque-limit", "1,2,3,4,5,x"), "--torque-limit")
    _one_line_error(_plan("--vel-limit", "1,2,3,4,5,0"), "velocity limit of joint 6")
    _one_line_error(_plan("--grid", "100000x100000"), "needs about", "GiB")
    _one_line_error(_plan("--grid", "350by500"), "NxM")
    _one_line_error(_plan("--learner-opt", "alpha"), "KEY=VALUE")
    _one_line_error(_plan("--learner-opt", "alpa=0.3"), "no option alpa")
    _one_line_error(_plan("--learner", "topto-sarsa", "--learner-opt", "alpa=0.3"), "no option alpa")
    _one_line_error(_plan("--robot", "iiwa", "--torque-limit", "1,2,3,4,5,6"), "7 joints")


@pytest.mark.parametrize("args, fragment", [
    (["--learner", "topto-sarsa", "--learner-opt", "alpha=abc"], "alpha must be a number"),
    (["--learner", "topto-sarsa", "--learner-opt", "stall_guard=no"], "stall_guard must be true or false"),
    (["--plant", "mujoco", "--plant-opt", "substeps=abc"], "substeps must be an integer"),
    (["--plant", "mujoco", "--plant-opt", "tracking=perfect"], "tracking must be one of closed-loop, ideal"),
    (["--plant-opt", "mismatch=none"], "'mismatch' is not a plant option: use --mismatch"),
    (["--mismatch", "defualt"], "unknown mismatch profile 'defualt'"),
    (["--marking", "papr"], "unknown update 'papr'"),
    (["--max-interactions", "0"], "max interactions must be an integer in [1, 100000]"),
    (["--plant-opt", "control_period=0.002"], "use --control-period"),
    (["--seed", "-1"], "seed must be an integer"),
    (["--control-period", "inf"], "control period must be a number in [1e-05, 0.1] s, got inf"),
    (["--grid", "3x2"], "no action leaves the start state"),
])
def test_bad_options_are_answered_in_one_line(args, fragment, tmp_path):
    _one_line_error(_plan(*args, "--out", str(tmp_path / "o")), fragment)


def test_bad_run_directory_fails_before_learning(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    _one_line_error(_plan("--out", str(afile)), "is not a directory")


def test_bad_urdf_files_are_one_line(tmp_path):
    empty = tmp_path / "empty.urdf"
    empty.write_text("")
    _one_line_error(_plan("--robot", str(empty)), "malformed XML")
    wrong = tmp_path / "wrong.urdf"
    wrong.write_text("<sdf/>")
    _one_line_error(_plan("--robot", str(wrong)), "not <robot>")


def test_episode_cap_is_an_error_not_silent(tmp_path):
    _one_line_error(_plan("--learner", "topto-sarsa", "--episodes", "20", "--out", str(tmp_path / "cap")),
                    "no successful episode in 20")
    # A learner without an episode cap says so rather than ignoring the option.
    _one_line_error(_plan("--episodes", "20", "--out", str(tmp_path / "plus")),
                    "learner 'topto-sarsa-plus' has no episode cap")


def test_an_over_limit_trajectory_is_never_sent_to_the_plant(tmp_path):
    """A learner that ignores the action ranges: plan() refuses before the plant sees it."""
    import types

    from topto import hookimpl
    from topto.app.plan import PlanConfig, plan
    from topto.core.safety import SafetyError
    from topto.learners.base import Learner, LearnResult
    from topto.plants.base import Plant
    from topto.plugins import Registry

    class Reckless(Learner):
        name = "reckless"

        def learn(self, problem, *, state=None, progress=None):
            path = np.full(problem.grid.n, problem.grid.m - 1)
            path[0] = path[-1] = 0
            return LearnResult(self.name, path, 1.0, "solved")

    executed = []

    class RecordingPlant(Plant):  # records what it is sent; cannot move anything
        name = "recording"

        def __init__(self, robot, control_period=1e-3, seed=0):
            self.control_period = control_period

        def execute(self, trajectory):
            executed.append(trajectory)
            raise AssertionError("an unsafe trajectory reached the plant")

    plugin = types.ModuleType("unsafe_test_plugin")
    plugin.register_learners = hookimpl(lambda register: register("reckless", Reckless))
    plugin.register_plants = hookimpl(lambda register: register("recording", RecordingPlant))
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "unsafe-test")
    refused = r"not sent to the plant: joint\d (velocity|acceleration) .* at t = .* s is outside its limit"
    with pytest.raises(SafetyError, match=refused):
        plan(PlanConfig(learner="reckless", plant="recording", grid=(60, 40), out=str(tmp_path / "r")),
             registry=reg)
    assert executed == []
    # What was learnt is still recorded for inspection, marked as not executed.
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["step1"]["execution"]["executed"] is False


def test_config_file_with_command_line_override(tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text('path = "cosine"\nlearner = "dp"\ngrid = [120, 80]\nseed = 5\n'
                   '[limits]\nacceleration = [40, 40, 60, 70, 70, 70]\n')
    result = _plan("--config", str(cfg), "--grid", "100x60", "--out", str(tmp_path / "c"), "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["path"] == "cosine" and summary["seed"] == 5
    assert summary["grid"] == [100, 60]                       # the command line wins
    assert summary["limits"]["acceleration"] == [40, 40, 60, 70, 70, 70]


def test_files_named_in_a_config_are_found_from_its_folder(tmp_path, monkeypatch):
    """As in a sweep file: cell/plan.toml naming "pick.csv" means cell/pick.csv, from any folder."""
    from topto.app.config import load_config

    cell = tmp_path / "cell"
    cell.mkdir()
    shutil.copy(os.path.join(EXAMPLES, "paths", "topto6_pick_place.csv"), cell / "pick.csv")
    (cell / "plan.toml").write_text('path = "pick.csv"\nrobot = "topto6"\nmismatch = "mild"\n')
    monkeypatch.chdir(tmp_path)
    fields = load_config(os.path.join("cell", "plan.toml"))
    assert fields["path"] == str(cell / "pick.csv") and fields["robot"] == "topto6" and fields["mismatch"] == "mild"


@pytest.mark.parametrize("text, fragment", [
    ("path = \n", "malformed TOML"),
    ("pth = 'line'\n", "unknown key 'pth'"),
    ("seed = 'one'\n", "'seed' has the wrong type"),
    ("[limits]\nsnap = [1]\n", "unknown limit 'snap'"),
    ("[limits]\njerk = [1]\n", "jerk limits have 1 values, the robot has 6 joints"),
    ("[limits]\ntorque = 'x'\n", "limits.torque must be a list"),
    ("grid = 'big'\n", "NxM"),
    ("max-interactions = 3\nmax_interactions = 5\n", "'max-interactions' and 'max_interactions' are the same"),
    ("[plant_options]\nsettle-s = 0.1\nsettle_s = 0.2\n", "[plant_options] gives 'settle_s' twice"),
])
def test_bad_config_files(tmp_path, text, fragment):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    _one_line_error(_plan("--config", str(cfg)), fragment)
    _one_line_error(_plan("--config", str(tmp_path / "none.toml")), "config file not found")


@pytest.mark.parametrize("args, fragment", [
    (["--vel-limit", "1_0,3,3,3,3,3"], "must be comma-separated numbers, got '1_0,3,3,3,3,3'"),
    (["--acc-limit", "\u0661,3,3,3,3,3"], "must be comma-separated numbers"),
])
def test_numbers_python_reads_but_a_person_does_not_write_are_refused(args, fragment):
    """float("1_0") is 10 and float("١") (an Arabic-Indic one) is 1: a typo would become a limit."""
    _one_line_error(_plan(*args, "--learner", "dp"), fragment)


@pytest.mark.parametrize("name, text, fragment", [
    ("p.csv", "0,0,0,0,0,0\n0.1,1_0,0,0,0,0\n", "line 2 has a value that is not a number"),
    ("p.csv", "0,0,0,0,0,0\n0.1,\u0661,0,0,0,0\n", "line 2 has a value that is not a number"),
    ("p.json", '{"q": [[0,0,0,0,0,0], [true,0,0,0,0,0]]}', "waypoints must be lists of numbers"),
])
def test_waypoints_are_plain_numbers(tmp_path, name, text, fragment):
    target = tmp_path / name
    target.write_text(text, encoding="utf-8")
    _one_line_error(_plan("--path", str(target), "--learner", "dp"), fragment)


def test_spline_overshooting_a_position_limit_is_refused(tmp_path, robot):
    """Waypoints inside the limits, but the spline between them goes outside."""
    up = robot.position_upper[2]
    rows = [[0, 0, up - 0.3, 0, 0, 0], [0.1, 0, up - 1e-4, 0, 0, 0], [0.2, 0, up - 1e-4, 0, 0, 0],
            [0.3, 0, up - 0.3, 0, 0, 0]]
    file = tmp_path / "near.csv"
    file.write_text("\n".join(",".join(f"{v:.6f}" for v in r) for r in rows))
    _one_line_error(_plan("--path", str(file), "--learner", "dp"), "outside its limits", "joint3")


def test_usage_errors_from_the_console_script_are_one_line():
    import subprocess
    import sys

    for args, fragment in ((["plan", "--episodes", "1.5"], "Invalid value for '--episodes'"),
                           (["plan", "--frobnicate"], "No such option: --frobnicate")):
        proc = subprocess.run([sys.executable, "-m", "topto.app.cli", *args], capture_output=True, text=True)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert lines[0].startswith("topto: error: ") and fragment in lines[0]


def test_far_too_small_limits_are_refused_before_sampling(tmp_path):
    _one_line_error(_plan("--learner", "dp", "--acc-limit", ",".join(["1e-9"] * 6), "--out", str(tmp_path / "x")),
                    "are the limits far too small")


def test_config_path_may_be_a_waypoint_file(tmp_path):
    wp = tmp_path / "wp.csv"
    wp.write_text("0,0,0,0,0,0\n0.2,0.1,0.1,0,0.1,0.2\n")
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'path = "{wp}"\nlearner = "dp"\ngrid = "80x60"\n')
    result = _plan("--config", str(cfg), "--out", str(tmp_path / "o"), "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["path"] == "joint"


def test_odd_waypoint_values_and_small_robots(tmp_path):
    huge = tmp_path / "huge.json"
    huge.write_text('{"q": [[0,0,0,0,0,0],[1' + "0" * 400 + ',0,0,0,0,0]]}')
    _one_line_error(_plan("--path", str(huge)), "lists of numbers")
    wide = tmp_path / "wide.csv"
    wide.write_text("s,joint1,joint2,joint3,joint4,joint5,joint6\n-1e308,0,0,0,0,0,0\n1e308,0.1,0,0,0,0,0\n")
    _one_line_error(_plan("--path", str(wide)), "span more than floating point")
    one = tmp_path / "one.urdf"
    one.write_text('<robot name="one"><link name="a"/><link name="b"><inertial><mass value="1"/>'
                   '<inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>'
                   '<joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>'
                   '<limit lower="-3" upper="3" effort="10" velocity="1"/></joint></robot>')
    _one_line_error(_plan("--robot", str(one), "--acc-limit", "1"), "needs at least 6 joints")
    _one_line_error(_plan("--plant", "mujoco", "--plant-opt", "bandwidth_hz=1e308", "--learner", "dp"),
                    "bandwidth_hz must be a number in (0, 10000]")
    bad_profile = tmp_path / "bad-mismatch.toml"
    bad_profile.write_text("payload = -2\n")
    _one_line_error(_plan("--mismatch", str(bad_profile), "--learner", "dp"), "payload must be a number in [0, 1000]")


@pytest.mark.slow
def test_headline_command_runs_both_steps(tmp_path):
    """`topto plan --plant mujoco --path cosine`: one line per run, the final table, a clean last run."""
    result = runner.invoke(app, ["plan", "--plant", "mujoco", "--path", "cosine", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    runs = [ln for ln in result.stdout.splitlines() if ln.startswith("run ") and "T = " in ln]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(runs) == summary["final"]["interactions"] >= 2
    assert "0 samples over a limit" in runs[-1] and "samples over a limit" in runs[0]
    assert "final: status" in result.stdout and "violation-free" in result.stdout
    assert summary["mismatch"]["name"] == "default" and summary["learner"] == "topto-sarsa-plus"


def test_step2_with_json_keeps_stdout_for_the_json(tmp_path):
    result = runner.invoke(app, ["plan", "--plant", "mujoco", "--path", "line", "--learner", "dp",
                                 "--out", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["final"]["status"] == "violation-free"
    assert "run   0 (1 of at most 300): T = " in result.stderr


def test_progress_line_of_a_single_run_says_one_of_one(tmp_path):
    """With --max-interactions 1 the line read "run 0/0", as if no run had been made."""
    result = runner.invoke(app, ["plan", "--plant", "mujoco", "--path", "line", "--learner", "dp",
                                 "--max-interactions", "1", "--no-figures", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "run   0 (1 of at most 1): T = " in result.stdout and "0/0" not in result.stdout


def test_pybullet_line_runs_both_steps_and_json_stdout_stays_clean(tmp_path):
    """The issue's bar, `topto plan --plant pybullet --path line`, in a real process: PyBullet
    prints on file descriptor 1 from C, which must not reach `--json`'s stdout."""
    import subprocess

    proc = subprocess.run([sys.executable, "-m", "topto.app.cli", "plan", "--plant", "pybullet", "--path", "line",
                           "--out", str(tmp_path), "--json"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["plant"] == "pybullet" and summary["final"]["status"] == "violation-free"
    assert summary["final"]["violations"] == 0 and summary["interactions"][0]["violations"] > 0
    assert (tmp_path / "plant_model.urdf").is_file()


def test_a_table_written_to_a_pipe_is_not_cut_at_80_columns(tmp_path):
    """`topto compare … > log` cut its table to "topto-s…" and "converg…"."""
    import subprocess

    proc = subprocess.run([sys.executable, "-m", "topto.app.cli", "compare", "--learners", "topto-sarsa-plus,dp",
                           "--seeds", "1", "--grid", "60x80", "--episodes", "2000", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "topto-sarsa-plus" in proc.stdout and "converged" in proc.stdout and "…" not in proc.stdout
    assert max(len(line) for line in proc.stdout.splitlines()) > 80


def test_plan_json_names_the_default_mismatch_it_ran_with(tmp_path):
    """It recorded null for a run on the `default` profile; resuming such a run directory still works."""
    out = tmp_path / "run"
    result = _plan("--plant", "pinocchio", "--learner", "dp", "--grid", "60x40", "--out", str(out))
    assert result.exit_code == 0, result.output
    record = json.loads((out / "plan.json").read_text())
    assert record["config"]["mismatch"] == "default"
    assert json.loads((out / "summary.json").read_text())["mismatch"]["name"] == "default"
    again = _plan("--plant", "pinocchio", "--learner", "dp", "--grid", "60x40", "--out", str(out))
    assert "holds runs of another configuration" not in again.output
