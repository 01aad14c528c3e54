"""``topto export`` (issue 18 item 1): a run directory's trajectory as ROS 2 JointTrajectory
(YAML, JSON), CSV and .npz, read back and checked point by point against the rebuilt
trajectory and the run's limits; every bad input answered in one line."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import one_line_error
from typer.testing import CliRunner

from topto.app.cli import app
from topto.app.export import FORMATS, export
from topto.app.plan import PlanConfig, plan
from topto.core.errors import ConfigError
from topto.core.safety import SafetyError

runner = CliRunner()
ROBOT_URDF = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "topto", "robots",
                          "topto6.urdf")
#: Joint 2 at 101 N·m makes the Pinocchio plant's line need several runs (tests/test_marking.py).
TORQUE = [101.0, 101.0, 35.0, 8.0, 6.5, 6.5]


@pytest.fixture(scope="module")
def line_run(tmp_path_factory):
    """A few runs on the Pinocchio plant on a small grid (the result keeps each run's trajectory)."""
    out = tmp_path_factory.mktemp("export") / "line"
    result = plan(PlanConfig(path="line", plant="pinocchio", mismatch="mild", learner="dp", grid=(60, 80),
                             torque=TORQUE, max_interactions=20, out=str(out)))
    assert len(result.interactions) >= 2, "the case must need several runs to export one of them"
    assert result.summary["final"]["T"] == result.final.learned.T
    return result


def _export(*args):
    return runner.invoke(app, ["export", *map(str, args)])


def _limits(result):
    return np.array(result.summary["limits"]["velocity"]), np.array(result.summary["limits"]["acceleration"])


def _within_limits(result, qd, qdd):
    velocity, acceleration = _limits(result)
    assert np.all(np.abs(qd) <= velocity) and np.all(np.abs(qdd) <= acceleration)


def _nanoseconds(points):
    stamps = [p["time_from_start"] for p in points]
    for stamp in stamps:
        assert set(stamp) == {"sec", "nanosec"}
        assert isinstance(stamp["sec"], int) and isinstance(stamp["nanosec"], int)
        assert 0 <= stamp["nanosec"] < 10 ** 9 and stamp["sec"] >= 0
    return np.array([s["sec"] * 10 ** 9 + s["nanosec"] for s in stamps], dtype=np.int64)


def _check_message(message, result, trajectory, rate):
    """A JointTrajectory read back: its fields, its time stamps at 1/rate, its points those of the
    trajectory at those times, every one within the run's limits."""
    assert set(message) == {"header", "joint_names", "points"}
    assert message["header"] == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}
    assert message["joint_names"] == result.summary["joint_names"] == list(result.robot.joint_names)
    points = message["points"]
    for point in points:
        assert set(point) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
        assert point["effort"] == []
        assert all(len(point[k]) == 6 for k in ("positions", "velocities", "accelerations"))
    ns = _nanoseconds(points)
    step = round(1e9 / rate)
    assert ns[0] == 0 and np.all(np.abs(np.diff(ns) - step) <= 1)
    t = np.arange(len(points)) / rate
    assert t[-1] >= trajectory.duration > t[-2]
    expected = trajectory.at(t)
    q, qd, qdd = (np.array([p[k] for p in points]) for k in ("positions", "velocities", "accelerations"))
    np.testing.assert_allclose(q, expected.q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qd, expected.qd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qdd, expected.qdd, rtol=1e-12, atol=1e-12)
    _within_limits(result, qd, qdd)


def _read_csv(file):
    with open(file, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) for v in row] for row in rows[1:]])


def _columns(robot, torques=True):
    names = robot.joint_names
    head = ["t", "s", "sd", "sdd", *(f"{c}_{j}" for c in ("q", "qd", "qdd") for j in names)]
    return head + ([f"tau_{j}" for j in names] if torques else [])


# Formats read back ------------------------------------------------------------------------

def test_ros2_json_of_the_final_run_at_500_hz(line_run, tmp_path):
    target = tmp_path / "traj.json"
    result = _export(line_run.run_dir, "--format", "ros2-json", "--rate", 500, "-o", target)
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == str(target)
    assert f"run {line_run.final.k}, the final one" in result.stderr
    with open(target) as fh:
        message = json.load(fh)
    _check_message(message, line_run, line_run.final.trajectory, 500)


def test_ros2_yaml_reads_back_with_a_plain_yaml_reader_as_the_json_does(line_run, tmp_path):
    yaml = pytest.importorskip("yaml")
    files = {fmt: tmp_path / f"traj.{fmt}" for fmt in ("ros2-yaml", "ros2-json")}
    for fmt, file in files.items():
        assert _export(line_run.run_dir, "--format", fmt, "--rate", 250, "-o", file).exit_code == 0
    with open(files["ros2-yaml"]) as fh:
        message = yaml.safe_load(fh)
    _check_message(message, line_run, line_run.final.trajectory, 250)
    with open(files["ros2-json"]) as fh:
        assert message == json.load(fh)           # every float read back bit for bit


def test_yaml_floats_are_floats_to_yaml_1_1_readers():
    """``repr`` writes 1e-05: a string to YAML 1.1 (PyYAML) without a dot in the mantissa."""
    yaml = pytest.importorskip("yaml")
    from topto.app.export import _yaml_float

    for x in (1e-05, -1e-300, 1e16, 5e-324, 0.0, -0.0, 123.0, 0.1, -2.5e-7, 1.7976931348623157e308):
        value = yaml.safe_load(f"x: {_yaml_float(x)}")["x"]
        assert isinstance(value, float) and value == x and str(value) == str(x)


def test_csv_at_the_control_period_is_trajectory_csv_with_the_measured_torques(line_run, tmp_path):
    target = tmp_path / "traj.csv"
    assert _export(line_run.run_dir, "--format", "csv", "-o", target).exit_code == 0
    header, table = _read_csv(target)
    assert header == _columns(line_run.robot)
    final = line_run.final
    folder = os.path.join(line_run.run_dir, "interactions", f"{final.k:03d}")
    stored = np.loadtxt(os.path.join(folder, "trajectory.csv"), delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, :stored.shape[1]], stored, rtol=1e-9, atol=1e-12)
    sample = final.trajectory.sample(line_run.config.control_period)
    np.testing.assert_allclose(table[:, 4:10], sample.q, rtol=1e-12, atol=1e-12)
    _within_limits(line_run, table[:, 10:16], table[:, 16:22])
    # The Pinocchio plant measures at the control period: the torques are its samples.
    meas, tau = final.measurement, table[:, 22:]
    inside = (table[:, 0] >= meas.t[0] - 1e-12) & (table[:, 0] <= meas.t[-1] + 1e-12)
    assert inside.sum() == meas.t.size
    np.testing.assert_allclose(tau[inside], meas.tau, rtol=1e-12, atol=1e-9)
    assert np.all(np.isnan(tau[~inside]))


def test_npz_has_one_plain_array_per_csv_column(line_run, tmp_path):
    for fmt in ("csv", "npz"):
        assert _export(line_run.run_dir, "--format", fmt, "--rate", 2000, "-o", tmp_path / f"t.{fmt}").exit_code == 0
    header, table = _read_csv(tmp_path / "t.csv")
    with np.load(tmp_path / "t.npz", allow_pickle=False) as z:
        assert list(z.files) == header
        for k, name in enumerate(header):
            assert z[name].dtype == np.float64 and z[name].shape == (table.shape[0],)
            np.testing.assert_array_equal(z[name], table[:, k])      # %.17g: every bit; NaN where unmeasured
        np.testing.assert_allclose(np.diff(z["t"]), 1 / 2000, rtol=1e-9)


def test_a_20_khz_csv_is_within_the_limits_at_every_point(line_run, tmp_path):
    target = tmp_path / "drive.csv"
    result = _export(line_run.run_dir, "--format", "csv", "--rate", 20000, "-o", target)
    assert result.exit_code == 0, result.output
    header, table = _read_csv(target)
    assert header == _columns(line_run.robot)
    t = table[:, 0]
    np.testing.assert_allclose(np.diff(t), 5e-5, rtol=1e-9)
    trajectory = line_run.final.trajectory
    assert t[-1] >= trajectory.duration > t[-2]
    np.testing.assert_allclose(table[:, 4:10], trajectory.at(np.arange(t.size) / 20000).q, rtol=1e-12, atol=1e-12)
    _within_limits(line_run, table[:, 10:16], table[:, 16:22])
    # Torques between two measured samples are interpolated; none is made up outside their span.
    meas = line_run.final.measurement
    inside = (t >= meas.t[0]) & (t <= meas.t[-1])
    np.testing.assert_allclose(table[inside, 22], np.interp(t[inside], meas.t, meas.tau[:, 0]), rtol=1e-12)
    assert np.all(np.isnan(table[~inside, 22:]))


def test_run_k_exports_that_run_and_run_0_is_step_1s(line_run, tmp_path):
    names = line_run.summary["joint_names"]
    for k in (0, 1):
        target = tmp_path / f"run{k}.json"
        result = _export(line_run.run_dir, "--format", "ros2-json", "--run", k, "--rate", 1000, "-o", target)
        assert result.exit_code == 0, result.output
        assert f"run {k}" in result.stderr and ("step 1's" in result.stderr) == (k == 0)
        message = json.loads(target.read_text())
        _check_message(message, line_run, line_run.interactions[k].trajectory, 1000)
    step1 = np.loadtxt(os.path.join(line_run.run_dir, "trajectory.csv"), delimiter=",", skiprows=1)
    q = np.array([p["positions"] for p in json.loads((tmp_path / "run0.json").read_text())["points"]])
    np.testing.assert_allclose(q, step1[:, 4:4 + len(names)], rtol=1e-9, atol=1e-12)


def test_the_python_api_returns_what_it_wrote(line_run, tmp_path):
    written = export(line_run.run_dir, "npz", str(tmp_path / "a.npz"), rate=100.0)
    assert (written.k, written.final, written.rate, written.torques) == (line_run.final.k, True, 100.0, True)
    assert written.duration == pytest.approx(line_run.final.trajectory.duration, rel=1e-15)
    with np.load(written.file, allow_pickle=False) as z:
        assert z["t"].size == written.points
    assert FORMATS == ("ros2-yaml", "ros2-json", "csv", "npz")


# The run directory's own files ------------------------------------------------------------

def test_a_run_on_a_copied_urdf_and_waypoint_file_exports_from_the_run_directory(tmp_path):
    """The robot is rebuilt from the run directory's robot.urdf (the original may be gone); the
    waypoint file must still be there and unchanged (the run directory keeps the path at its
    grid columns only)."""
    urdf, waypoints = tmp_path / "arm.urdf", tmp_path / "wp.csv"
    shutil.copy(ROBOT_URDF, urdf)
    waypoints.write_text("\n".join(",".join(f"{0.3 * k * s:.3f}" for k in range(1, 7)) for s in (0, 0.5, 1)))
    out = tmp_path / "run"
    result = plan(PlanConfig(robot=str(urdf), path=str(waypoints), acceleration=[50, 42, 70, 80, 80, 80],
                             plant="pinocchio", learner="dp", grid=(40, 40), max_interactions=1, out=str(out)))
    assert result.summary["path"] == "joint"
    os.unlink(urdf)
    target = tmp_path / "t.json"
    assert _export(out, "--format", "ros2-json", "--rate", 400, "-o", target).exit_code == 0
    _check_message(json.loads(target.read_text()), result, result.final.trajectory, 400)
    waypoints.write_text("\n".join(",".join(f"{0.31 * k * s:.3f}" for k in range(1, 7)) for s in (0, 0.5, 1)))
    one_line_error(_export(out, "--format", "csv", "-o", tmp_path / "x.csv"), "differs from",
                    "a waypoint file edited?")
    os.unlink(waypoints)
    one_line_error(_export(out, "--format", "csv", "-o", tmp_path / "x.csv"), f"waypoint file {waypoints} is gone")
    assert not (tmp_path / "x.csv").exists()


# Refusals ---------------------------------------------------------------------------------

def _edited_copy(line_run, tmp_path, edit):
    out = tmp_path / "copy"
    shutil.copytree(line_run.run_dir, out)
    summary = json.loads((out / "summary.json").read_text())
    edit(summary)
    (out / "summary.json").write_text(json.dumps(summary))
    return out


def test_a_sample_over_a_limit_is_refused_and_nothing_is_written(line_run, tmp_path):
    """The joint fastest relative to its limit gets a limit 1.5 times below its peak (summary.json edited)."""
    sample = line_run.final.trajectory.sample(line_run.config.control_period)
    velocity, _ = _limits(line_run)
    peak = np.abs(sample.qd).max(axis=0)
    j = int(np.argmax(peak / velocity))
    joint = line_run.robot.joint_names[j]

    def slower(summary):
        summary["limits"]["velocity"][j] = float(peak[j] / 1.5)

    out = _edited_copy(line_run, tmp_path, slower)
    folder = tmp_path / "exports"
    folder.mkdir()
    for fmt in FORMATS:
        line = one_line_error(_export(out, "--format", fmt, "-o", folder / "t"), f"not exported: joint {joint} "
                               "velocity", " at t = ", "× its limit", f"run {line_run.final.k} at 1000 Hz")
        assert float(line.split(" is ")[1].split("×")[0]) == pytest.approx(1.5, rel=1e-5)
    assert os.listdir(folder) == []              # no file, no temporary left behind
    with pytest.raises(SafetyError, match="not exported"):
        export(str(out), "csv", str(folder / "t.csv"))


def test_a_real_process_refuses_in_one_line(line_run, tmp_path):
    def slower(summary):
        summary["limits"]["acceleration"] = [a * 0.25 for a in summary["limits"]["acceleration"]]

    out = _edited_copy(line_run, tmp_path, slower)
    proc = subprocess.run([sys.executable, "-m", "topto.app.cli", "export", str(out), "--format", "ros2-yaml",
                           "-o", str(tmp_path / "t.yaml")], capture_output=True, text=True)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("topto: error: not exported: joint ") and "acceleration" in lines[0]
    assert not (tmp_path / "t.yaml").exists()


def test_a_run_directory_with_no_final_trajectory_yet(line_run, tmp_path):
    def interrupted(summary):
        summary["final"] = {"status": "interrupted", "interactions": len(summary["interactions"]),
                            "error": "interrupted by the user (Ctrl-C)"}

    out = _edited_copy(line_run, tmp_path, interrupted)
    count = len(line_run.interactions)
    one_line_error(_export(out, "--format", "csv", "-o", tmp_path / "t.csv"),
                    "has no final trajectory yet (final status: interrupted)",
                    f"--run K (its runs are 0–{count - 1})")
    assert _export(out, "--format", "csv", "--run", count - 1, "-o", tmp_path / "t.csv").exit_code == 0


@pytest.mark.parametrize("case, fragment", [
    ("missing", "no such run directory"),
    ("not-a-run", "is not a run directory of topto plan (no summary.json)"),
    ("run-99", "has no run 99: its runs are 0–"),
    ("run-negative", "--run must be an integer ≥ 0, got -1"),
    ("format", "unknown export format 'ros2' (known: ros2-yaml, ros2-json, csv, npz)"),
    ("rate-0", "--rate must be a number in (0, 1e+06] Hz, got 0.0"),
    ("rate-negative", "--rate must be a number in (0, 1e+06] Hz, got -5.0"),
    ("rate-nan", "--rate must be a number in (0, 1e+06] Hz, got nan"),
    ("rate-high", "--rate must be a number in (0, 1e+06] Hz, got 2000000.0"),
    ("out-is-a-folder", "it is a directory"),
    ("out-under-a-file", "is a file, not a folder"),
])
def test_bad_input_is_one_line_with_exit_status_2(line_run, tmp_path, case, fragment):
    run_dir, target = line_run.run_dir, tmp_path / "t.csv"
    args = {"format": "csv", "rate": None, "run": None}
    if case == "missing":
        run_dir = tmp_path / "nowhere"
    elif case == "not-a-run":
        run_dir = tmp_path / "empty"
        run_dir.mkdir()
    elif case.startswith("run-"):
        args["run"] = {"run-99": 99, "run-negative": -1}[case]
    elif case == "format":
        args["format"] = "ros2"
    elif case.startswith("rate-"):
        args["rate"] = {"rate-0": "0", "rate-negative": "-5", "rate-nan": "nan", "rate-high": "2e6"}[case]
    elif case == "out-is-a-folder":
        target = tmp_path
    elif case == "out-under-a-file":
        (tmp_path / "file.txt").write_text("x")
        target = tmp_path / "file.txt" / "t.csv"
    extra = [*(["--rate", args["rate"]] if args["rate"] else []), *(["--run", args["run"]] if args["run"] else [])]
    before = sorted(os.listdir(tmp_path))
    one_line_error(_export(run_dir, "--format", args["format"], *extra, "-o", target), fragment)
    assert sorted(os.listdir(tmp_path)) == before


def test_the_python_api_raises_config_errors(line_run, tmp_path):
    with pytest.raises(ConfigError, match="has no run 42"):
        export(line_run.run_dir, "csv", str(tmp_path / "t.csv"), run=42)
    with pytest.raises(ConfigError, match="--rate must be"):
        export(line_run.run_dir, "csv", str(tmp_path / "t.csv"), rate=float("inf"))
    assert not (tmp_path / "t.csv").exists()
