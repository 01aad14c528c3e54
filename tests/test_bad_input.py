"""Every bad input to the command line is answered in one line, with exit status 2 and no
traceback (issue 7): the cases tests/test_cli.py, test_paths.py, test_robots.py and
test_mismatch.py leave out, as one table, then plugins that fail to import, infeasible
problems, replay torque logs and the other commands."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import one_line_error
from typer.testing import CliRunner

from topto.app.cli import app

runner = CliRunner()

ONE_JOINT = ('<robot name="one"><link name="base"/><link name="l1"><inertial><mass value="{mass}"/>'
             '<inertia ixx="{mass}" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>'
             '<joint name="j1" type="{type}"><parent link="base"/><child link="l1"/><axis xyz="{axis}"/>'
             '<limit lower="{lower}" upper="1" effort="10" velocity="1"/></joint></robot>')


def _urdf(**values):
    return ONE_JOINT.format(**{"mass": "1", "type": "revolute", "axis": "0 0 1", "lower": "-1", **values})


#: File name → content (str or bytes) of the files the table refers to as FILE:name.
FILES = {
    "empty.csv": "",
    "empty.json": "",
    "one.csv": "0,0,0,0,0,0\n",
    "header.csv": "joint1,joint2,joint3,joint4,joint5,joint6\n",
    "nan.json": '{"q": [[0,0,0,0,0,0],[NaN,0,0,0,0,0]]}',
    "back.json": '{"s": [0, 0.5, 0.4], "q": [[0,0,0,0,0,0],[0.1,0,0,0,0,0],[0.2,0,0,0,0,0]]}',
    "s3.json": '{"s": [0, 1, 2], "q": [[0,0,0,0,0,0],[0.1,0,0,0,0,0]]}',
    "seven.csv": "0,0,0,0,0,0,0\n0.1,0,0,0,0,0,0\n",
    "six.json": "[[0,0,0,0,0,0],[0.1,0,0,0,0,0]]",
    "twice.csv": "0,0,0,0,0,0\n0,0,0,0,0,0\n",
    "binary.csv": b"\xff\xfe\x00\x01",
    "far.csv": "0,0,0,0,0,0\n1e300,0,0,0,0,0\n",
    "text.urdf": "hello world",
    "fixed.urdf": ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="fixed">'
                   '<parent link="a"/><child link="b"/></joint></robot>'),
    "continuous.urdf": _urdf(type="continuous"),
    "negative-mass.urdf": _urdf(mass="-1"),
    "inverted.urdf": _urdf(lower="2"),
    "no-axis.urdf": _urdf(axis="0 0 0"),
    "package.urdf": '<robot name="r"><link name="a"><visual><geometry><mesh filename="package://nowhere/x.stl"/>'
                    '</geometry></visual></link></robot>',
    "binary.toml": b"\xff\xfe\x00",
    "bom.toml": "\ufeffpath = 'nowhere.csv'\n",
    "options.toml": "learner_options = 5\n",
    "bool-limit.toml": "[limits]\ntorque = [true, 1, 1, 1, 1, 1]\n",
    "nested-limit.toml": "[limits.velocity]\nj1 = 1\n",
    "float-grid.toml": "grid = [1.5, 10]\n",
    "short-limit.toml": "[limits]\ntorque = [1, 1]\n",
    "nan-limit.toml": "[limits]\nvelocity = [nan, 1, 1, 1, 1, 1]\n",
    "nan-period.toml": "control_period = nan\n",
    "nan.toml": "payload = nan\n",
    "inf.toml": "mass_error = inf\n",
    "minus.toml": "coulomb_nm = [-1, 1, 1, 1, 1, 1]\n",
    "two.toml": "coulomb_nm = [1, 1]\n",
    "unknown.toml": "[mismatch]\nfoo = 1\n",
    "date.toml": "payload = 1979-05-27\n",
}

# (arguments of `topto plan`, fragments of the one line). FILE:name is a file of FILES.
CASES = [
    # Joint waypoint files.
    (["--path", "FILE:empty.csv"], ["empty.csv", "holds no waypoints"]),
    (["--path", "FILE:empty.json"], ["empty.json", "malformed JSON"]),
    (["--path", "FILE:one.csv"], ["need at least 2 waypoints, got 1"]),
    (["--path", "FILE:header.csv"], ["need at least 2 waypoints, got 0"]),
    (["--path", "FILE:nan.json"], ["waypoints must be finite numbers"]),
    (["--path", "FILE:back.json"], ["s must increase strictly (row 3: 0.4 after 0.5)"]),
    (["--path", "FILE:s3.json"], ["3 values of s for 2 waypoints"]),
    (["--path", "FILE:seven.csv"], ["waypoints have 7 joints, robot topto6 has 6"]),
    (["--robot", "iiwa", "--path", "FILE:six.json"], ["waypoints have 6 joints, robot iiwa has 7"]),
    (["--path", "FILE:twice.csv"], ["waypoints 1 and 2 are identical"]),
    (["--path", "FILE:binary.csv"], ["cannot read path file", "binary.csv"]),
    (["--path", "FILE:far.csv"], ["waypoint 2 puts joint joint1 at 1e+300 rad, outside its limits"]),
    (["--path", "FILE:"], ["back.json", "s must increase strictly"]),   # a folder: a program of its files
    # URDFs.
    (["--robot", "FILE:missing.urdf"], ["URDF file not found", "missing.urdf"]),
    (["--robot", "FILE:text.urdf"], ["malformed XML"]),
    (["--robot", "FILE:fixed.urdf"], ["the URDF has no actuated joints"]),
    (["--robot", "FILE:continuous.urdf", "--acc-limit", "1"], ["only revolute/prismatic joints"]),
    (["--robot", "FILE:negative-mass.urdf", "--acc-limit", "1"],
     ["child link of joint j1", "has mass -1 kg", "cannot be negative"]),
    (["--robot", "FILE:inverted.urdf", "--acc-limit", "1"], ["joint j1 has its lower position limit 2 above"]),
    (["--robot", "FILE:no-axis.urdf", "--acc-limit", "1"], ["joint j1 moves nothing"]),
    (["--robot", "FILE:package.urdf"], ["cannot resolve package://nowhere/"]),
    # Limits.
    (["--acc-limit", "-1,1,1,1,1,1"], ["acceleration limit of joint 1 is -1 rad/s²"]),
    (["--torque-limit", "nan,1,1,1,1,1"], ["torque limit of joint 1 is nan N·m"]),
    (["--vel-limit", "1e400,1,1,1,1,1"], ["velocity limit of joint 1 is inf rad/s"]),
    (["--vel-limit", ""], ["--vel-limit must be comma-separated numbers"]),
    (["--torque-limit", "1,1,1,1,1,1,1"], ["torque limits have 7 values, the robot has 6 joints"]),
    # Grids.
    (["--grid", "0x10"], ["grid 0x10 is too small"]),
    (["--grid", "10x10x10"], ["not of the form NxM"]),
    (["--grid", "99999999999999999999x2"], ["needs about", "PiB", "use a smaller --grid"]),
    # Config files (test_cli has malformed TOML, unknown keys and wrong scalar types).
    (["--config", "FILE:binary.toml"], ["cannot read config file"]),
    (["--config", "FILE:bom.toml"], ["path file not found: ", "nowhere.csv"]),   # the BOM is read past
    (["--config", "FILE:options.toml"], ["'learner_options' must be a table"]),
    (["--config", "FILE:bool-limit.toml"], ["limits.torque must be a list of numbers"]),
    (["--config", "FILE:nested-limit.toml"], ["limits.velocity must be a list of numbers"]),
    (["--config", "FILE:float-grid.toml"], ["not of the form NxM"]),
    (["--config", "FILE:short-limit.toml"], ["torque limits have 2 values"]),
    (["--config", "FILE:nan-limit.toml"], ["velocity limit of joint 1 is nan"]),
    (["--config", "FILE:nan-period.toml"], ["control period must be a number in [1e-05, 0.1] s, got nan"]),
    # Mismatch profiles, through the (simulated) Pinocchio plant.
    (["--mismatch", "FILE:nan.toml"], ["payload must be a number in [0, 1000], got nan"]),
    (["--mismatch", "FILE:inf.toml"], ["mass_error must be a number in [0, 0.9], got inf"]),
    (["--mismatch", "FILE:minus.toml"], ["coulomb_nm must be a list of numbers ≥ 0"]),
    (["--mismatch", "FILE:two.toml"], ["coulomb_nm has 2 values for 6 joints"]),
    (["--mismatch", "FILE:unknown.toml"], ["unknown key foo"]),
    (["--mismatch", "FILE:date.toml"], ["payload must be a number"]),
    (["--mismatch", "FILE:binary.toml"], ["cannot read mismatch profile file"]),
    (["--mismatch", "FILE:missing.toml"], ["mismatch profile file not found"]),
]


def _one_line_error(result, fragments):
    one_line_error(result, *fragments)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad")
    for name, content in FILES.items():
        target = folder / name
        target.write_bytes(content) if isinstance(content, bytes) else target.write_text(content)
    return folder


@pytest.mark.parametrize("args, fragments", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_one_line(files, tmp_path, args, fragments):
    args = [str(files / a[5:]) if a.startswith("FILE:") else a for a in args]
    grid = [] if "--grid" in args else ["--grid", "60x40"]       # small, in case it gets that far
    result = runner.invoke(app, ["plan", *args, *grid, "--learner", "dp", "--max-interactions", "1",
                                 "--no-figures", "--out", str(tmp_path / "run")])
    _one_line_error(result, fragments)


def test_a_byte_order_mark_is_read_past(robot, tmp_path):
    """Spreadsheets and Windows editors start files with an invisible BOM: the header still names s."""
    from topto.paths.joint_file import joint_path

    target = tmp_path / "bom.csv"
    target.write_text("\ufeffs," + ",".join(robot.joint_names) + "\n0,0,0,0,0,0,0\n1,0.1,0.1,0,0,0,0\n",
                      encoding="utf-8")
    assert np.allclose(joint_path(robot, str(target)).q([1.0])[0], [0.1, 0.1, 0, 0, 0, 0])


def topto(*args, pythonpath=None):
    """The console script's code in a process of its own, installed plugins loaded."""
    env = {k: v for k, v in os.environ.items() if k != "TOPTO_DISABLE_PLUGIN_AUTOLOAD"}
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.run([sys.executable, "-m", "topto.app.cli", *args], capture_output=True, text=True, env=env)
    proc.exit_code, proc.output = proc.returncode, proc.stdout + proc.stderr
    return proc


def test_no_warning_reaches_stderr_in_a_real_process(files, tmp_path):
    """In-process runs hide warnings (pytest records them): a waypoint of 1e300 rad once added
    numpy's overflow warning above the error line."""
    _one_line_error(topto("plan", "--path", str(files / "far.csv"), "--out", str(tmp_path)), ["outside its limits"])


# Plugins that fail to import ------------------------------------------------------------

def _distribution(folder, name, module, source, *, target_module=None, target_source=None):
    """A throwaway installed plugin: NAME-0.1.dist-info with a `topto` entry point, its module."""
    info = folder / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[topto]\n{name} = {module}\n")
    (folder / f"{module}.py").write_text(source)
    if target_module:
        (folder / f"{target_module}.py").write_text(target_source)


@pytest.fixture(scope="module")
def broken_plugins(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plugins")
    _distribution(folder, "missing-dep", "topto_missing_dep", "import topto_no_such_backend_module\n")
    _distribution(folder, "bad-syntax", "topto_bad_syntax", "def register_learners(register:\n    pass\n")
    # Imports fine and registers a learner, whose own module is broken (found when used).
    _distribution(folder, "lazy", "topto_lazy",
                  "from topto import hookimpl\n\n@hookimpl\ndef register_learners(register):\n"
                  "    register('lazy-learner', 'topto_lazy_impl:Learner')\n",
                  target_module="topto_lazy_impl", target_source="class Learner(:\n")
    return folder


def test_a_plugin_that_fails_to_import_is_listed_and_the_others_load(broken_plugins):
    proc = topto("plugins", "--json", pythonpath=broken_plugins)
    assert proc.returncode == 0, proc.stderr
    rows = {r["name"]: r for r in json.loads(proc.stdout)}
    assert "ModuleNotFoundError: No module named 'topto_no_such_backend_module'" in rows["missing-dep"]["error"]
    error = rows["bad-syntax"]["error"]
    assert error.startswith("SyntaxError: ") and "topto_bad_syntax.py" in error
    assert rows["lazy"]["error"] is None and rows["lazy"]["registers"] == {"learner": ["lazy-learner"]}
    assert rows["topto"]["error"] is None and "dp" in rows["topto"]["registers"]["learner"]
    # The commands a plugin adds are listed with the rest (the replay plugin's was missing).
    assert rows["replay"]["registers"]["command"] == ["replay-answer"]
    assert rows["topto"]["registers"]["command"] == ["servo-sim"]
    table = topto("plugins", pythonpath=broken_plugins)
    assert table.returncode == 0 and "bad-syntax" in table.stdout and "SyntaxError" in table.stdout


@pytest.mark.parametrize("learner, fragments", [
    ("bad-syntax", ["unknown learner 'bad-syntax'", "plugin bad-syntax failed to load: SyntaxError"]),
    ("missing-dep", ["plugin missing-dep failed to load: ModuleNotFoundError"]),
    ("lazy-learner", ["learner 'lazy-learner' (plugin lazy): importing topto_lazy_impl failed: SyntaxError"]),
])
def test_a_name_from_a_broken_plugin_says_which_plugin_failed_and_why(broken_plugins, tmp_path, learner, fragments):
    proc = topto("plan", "--learner", learner, "--out", str(tmp_path), pythonpath=broken_plugins)
    _one_line_error(proc, fragments)


# Infeasible problems: the message says where the reachable set ends ---------------------

@pytest.fixture(scope="module")
def kinked_path(tmp_path_factory):
    """Joint 1 steps by 0.6 rad within Δs ≈ 0.04 at s = 0.5: there the MVC falls below the
    grid's first ṡ row, so no trajectory passes that column."""
    s = np.unique(np.r_[np.linspace(0, 1, 41), np.linspace(0.45, 0.55, 41)])
    q1 = 0.1 * s + 0.3 * np.tanh((s - 0.5) / 0.01)
    rows = [f"{a:.6f},{b:.6f},0,0.5,0,0.5,0" for a, b in zip(s, q1, strict=False)]
    target = tmp_path_factory.mktemp("kink") / "kink.csv"
    target.write_text("s,joint1,joint2,joint3,joint4,joint5,joint6\n" + "\n".join(rows) + "\n")
    return target


@pytest.mark.parametrize("learner", ["dp", "topto-sarsa", "sarsa"])
def test_an_infeasible_path_says_where_the_reachable_set_ends(kinked_path, tmp_path, learner):
    result = runner.invoke(app, ["plan", "--path", str(kinked_path), "--grid", "100x40", "--learner", learner,
                                 "--max-interactions", "1", "--no-figures", "--out", str(tmp_path)])
    _one_line_error(result, ["no trajectory reaches (s=1, ṡ=0)", "the reachable set ends at column 46 of 99",
                             "(s = 0.4646)"])


def test_marking_that_closes_every_way_says_where_the_reachable_set_ends(tmp_path):
    """Torque limits the line cannot keep at any speed on this grid: step 2 marks state after
    state until relearning finds no trajectory, and says after which run and where."""
    result = runner.invoke(app, ["plan", "--torque-limit", "60,60,30,8,6.5,6.5", "--grid", "60x40",
                                 "--learner", "dp", "--marking", "paper", "--no-figures", "--max-interactions", "100",
                                 "--out", str(tmp_path)])
    _one_line_error(result, ["relearning after run", "the reachable set ends at column", "(s = "])


# Replay torque logs through --resume (the reader's own cases: tests/test_replay_plugin.py) --

@pytest.mark.parametrize("what, rows, fragment", [
    ("a gap", [0.0, 0.001, "END-", "END"], "s without a sample after t = 0.001 s"),
    ("mN·m", "MILLI", "is the log in N·m?"),
    ("no samples", [], "needs a header and at least 2 samples"),
])
def test_a_bad_torque_log_is_one_line_on_resume(tmp_path, what, rows, fragment):
    pytest.importorskip("topto_replay", reason="the replay plugin is not installed")
    run = tmp_path / "run"
    first = topto("plan", "--plant", "replay", "--learner", "dp", "--grid", "60x40", "--no-figures",
                  "--out", str(run))
    assert first.returncode == 3, first.stderr
    folder = run / "replay" / "run-000"
    sent = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1)
    t = sent[:, 0]
    if rows == "MILLI":                                  # the robot's own log in mN·m
        times, tau = t, np.full(t.size, 50_000.0)
    else:
        times = np.array([{"END": t[-1], "END-": t[-2]}.get(r, r) for r in rows], dtype=float)
        tau = np.ones(times.size)
    header = "t," + ",".join(f"tau_joint{k}" for k in range(1, 7))
    body = "".join(f"{ti}" + f",{v}" * 6 + "\n" for ti, v in zip(times, tau, strict=False))
    (folder / "torques.csv").write_text(header + "\n" + body)
    proc = topto("plan", "--resume", str(run))
    _one_line_error(proc, ["run 0 on plant 'replay' failed", "torques.csv", fragment])


# The other commands and files ------------------------------------------------------------

@pytest.mark.parametrize("summary", ["not json", "[]", "{}", '{"joint_names": ["a"], "limits": {}}'])
def test_report_on_a_damaged_run_directory_is_one_line(tmp_path, summary):
    (tmp_path / "summary.json").write_text(summary)
    _one_line_error(runner.invoke(app, ["report", str(tmp_path)]),
                    [f"cannot draw the figures of {tmp_path}: a file of the run directory is damaged"])


def test_compare_without_learners_is_one_line(tmp_path):
    _one_line_error(runner.invoke(app, ["compare", "--learners", ",", "--out", str(tmp_path)]),
                    ["--learners needs at least one learner name"])


def _plan_json(folder, config):
    from topto.app.plan_record import PLAN_SCHEMA

    folder.mkdir(exist_ok=True)
    (folder / "plan.json").write_text(json.dumps({"schema": PLAN_SCHEMA, "config": config}))
    return str(folder)


@pytest.mark.parametrize("config, fragment", [
    ({"seed": "x"}, "'seed' must be an integer, got 'x'"),
    ({"velocity": "abc"}, "'velocity' must be a list of numbers or null"),
    ({"learner_options": [1]}, "'learner_options' must be a table"),
    ({"robot": 5}, "'robot' must be a name, got 5"),
    ({"path": None}, "'path' must be a name, got None"),
    ({"grid": [1]}, "'grid' must be two integers or null"),
    ({"mismatch": 5}, "'mismatch' must be a name or a profile or null"),
    ({"episodes": True}, "'episodes' must be an integer or null"),
])
def test_a_hand_edited_plan_json_is_one_line_on_resume(tmp_path, config, fragment):
    run = _plan_json(tmp_path / "run", config)
    _one_line_error(runner.invoke(app, ["plan", "--resume", run]), [f"--resume {run}: plan.json: {fragment}"])


def test_a_plan_json_grid_that_is_not_a_list_is_one_line(tmp_path):
    from topto.app.plan import resume_config
    from topto.core.errors import ConfigError

    with pytest.raises(ConfigError, match="'grid' must be two integers"):
        resume_config(_plan_json(tmp_path / "run", {"grid": 5}))


def test_servo_sim_port_out_of_range_is_one_line():
    _one_line_error(topto("servo-sim", "--port", "70000", "--duration", "0"), ["70000"])


@pytest.mark.parametrize("option, value, fragment", [
    ("--gear-ratio", "0", "gear ratio must be a number in (0, 1e+06], got 0.0"),
    ("--gear-ratio", "nan", "gear ratio must be a number in (0, 1e+06], got nan"),
    ("--gear-ratio", "-1", "gear ratio must be a number in (0, 1e+06], got -1.0"),
    ("--counts-per-rev", "0", "counts per rev must be an integer in [1, 2147483648], got 0"),
    ("--trip", "0.5", "trip must be a number in [1, 100] × the torque limit, got 0.5"),
])
def test_servo_sim_drive_settings_out_of_range_are_one_line(option, value, fragment):
    _one_line_error(topto("servo-sim", option, value, "--duration", "0"), [f"drive simulator: {fragment}"])


def test_a_plan_that_fails_before_recording_anything_leaves_no_run_directory(tmp_path):
    """A bad input found after the run directory was made (here: limits for 2 of 6 joints) removes
    the directory it made; one it did not make, or one with anything recorded, is kept."""
    from topto.app.plan import PlanConfig, plan
    from topto.core.errors import ConfigError

    fresh = tmp_path / "fresh"
    with pytest.raises(ConfigError, match="velocity limits have 2 values"):
        plan(PlanConfig(path="line", velocity=[1.0, 2.0], out=str(fresh)))
    assert not fresh.exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    with pytest.raises(ConfigError, match="velocity limits have 2 values"):
        plan(PlanConfig(path="line", velocity=[1.0, 2.0], out=str(mine)))
    assert mine.is_dir()
