"""The replay plugin: file exchange with a real robot, `--resume`, and every bad log refused.

A simulated plant (MuJoCo, `default` mismatch) stands in for the person at the robot
(`topto replay-answer`); everything else is the real command line in real processes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("topto_replay", reason="the replay plugin is not installed (pip install -e plugins/topto-replay)")

from topto.core.errors import MeasurementPending, PlantError, ToptoError  # noqa: E402
from topto_replay.log import read_torque_log  # noqa: E402


def topto(*args):
    """The command line in a process of its own, with installed plugins (tests load built-ins only)."""
    env = {k: v for k, v in os.environ.items() if k != "TOPTO_DISABLE_PLUGIN_AUTOLOAD"}
    return subprocess.run([sys.executable, "-m", "topto.app.cli", *args], capture_output=True, text=True, env=env)


@pytest.mark.slow
def test_plan_waits_for_each_log_and_resume_goes_on_to_a_violation_free_run(tmp_path):
    run = str(tmp_path / "run")
    first = topto("plan", "--plant", "replay", "--path", "line", "--learner", "dp", "--out", run)
    assert first.returncode == 3, first.stderr
    assert "waiting for a measurement" in first.stderr and f"topto plan --resume {run}" in first.stderr
    assert len([ln for ln in first.stderr.splitlines() if ln.strip()]) == 1
    summary = json.load(open(os.path.join(run, "summary.json")))
    assert summary["final"]["status"] == "awaiting-measurement" and summary["interactions"] == []
    header = open(os.path.join(run, "replay", "run-000", "trajectory.csv")).readline().strip().split(",")
    assert header[:4] == ["t", "s", "sd", "sdd"] and "q_joint1" in header and "qdd_joint6" in header
    for _ in range(6):
        answer = topto("replay-answer", run)
        assert answer.returncode == 0 and "torques.csv" in answer.stdout, answer.stderr
        resumed = topto("plan", "--resume", run, "--json")
        if resumed.returncode == 0:
            break
        assert resumed.returncode == 3, resumed.stderr
    summary = json.loads(resumed.stdout)
    assert summary["final"]["status"] == "violation-free" and summary["final"]["violations"] == 0
    runs = summary["interactions"]
    assert runs[0]["violations"] > 0 and len(runs) == len(os.listdir(os.path.join(run, "replay")))
    # The same numbers as running the loop on that plant directly (same seeds, same profile).
    direct = topto("plan", "--plant", "mujoco", "--path", "line", "--learner", "dp",
                   "--out", str(tmp_path / "direct"), "--json")
    reference = json.loads(direct.stdout)["interactions"]
    # The stand-in's torques.csv holds every bit (%.17g) and draws run k's noise as the direct
    # plant draws it for its k-th run: the same runs, to the 8th digit.
    T, T_direct = [r["T"] for r in runs], [r["T"] for r in reference]
    assert T == pytest.approx(T_direct, rel=1e-8), (T, T_direct)
    for mine, theirs in zip(runs, reference, strict=True):
        assert mine["max_torque_ratio"] == pytest.approx(theirs["max_torque_ratio"], abs=1e-8)


def test_a_resume_with_a_different_trajectory_is_refused(tmp_path):
    run = str(tmp_path / "run")
    topto("plan", "--plant", "replay", "--path", "line", "--learner", "dp", "--out", run)
    sent = os.path.join(run, "replay", "run-000", "trajectory.csv")
    with open(sent, "a") as f:
        f.write("1e3" + ",0" * 21 + "\n")
    proc = topto("plan", "--resume", run)
    assert proc.returncode == 2 and "differs from the trajectory this run would send" in proc.stderr


@pytest.mark.parametrize("args, message", [
    (["plan", "--resume", "/nonexistent/run"], "no such run directory"),
    (["plan", "--resume", "/tmp", "--seed", "3"], "drop --seed"),
    (["plan", "--resume", "RUN", "--torque-limit", "1,2,3,4,5,6"], "drop --torque-limit"),
])
def test_resume_errors_are_one_line(tmp_path, args, message):
    args = [str(tmp_path) if a == "RUN" else a for a in args]
    proc = topto(*args)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], proc.stderr


def test_resume_refuses_a_folder_without_a_run_configuration(tmp_path):
    proc = topto("plan", "--resume", str(tmp_path))
    assert proc.returncode == 2 and "run configuration not found" in proc.stderr


JOINTS = ("j1", "j2")


def _log(tmp_path, header, rows):
    target = tmp_path / "torques.csv"
    target.write_text(",".join(header) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return str(target)


GOOD = [(0.0, 1.0, 2.0), (0.001, 1.1, 2.1), (0.002, 1.2, 2.2)]


@pytest.mark.parametrize("header, rows, message", [
    (["t", "tau_j1"], [(0, 1), (0.001, 1), (0.002, 1)], "missing column(s) tau_j2"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, "x"), (0.001, 1, 2), (0.002, 1, 2)], "row 2, column tau_j2 is not a number"),
    (["t", "tau_j1", "tau_j2", "tau_j1"], [(0, 1, 2, 3)] * 3, "column tau_j1 appears 2 times"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, "nan"), (0.001, 1, 2), (0.002, 1, 2)], "column tau_j2 is not finite"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, 2), (0.002, 1, 2), (0.001, 1, 2)], "times must increase"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, 2), (0.0005, 1, 2)], "the log covers 0…0.0005 s"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, 2), (1000, 1, 2), (2000, 1, 2)], "milliseconds"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, 2), (0.0015, 1, 2), (0.0021, 1, 2), (0.002, 1, 2)], "increase"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, 2), (1.0, 1, 2), (1.001, 1, 2), (1.002, 1, 2)], "without a sample"),
    (["t", "tau_j1", "tau_j2"], [(0, 1000, 2), (0.001, 1, 2), (0.002, 1, 2)], "is the log in N·m"),
    (["t", "tau_j1", "tau_j2"], [(0, 1, 2, 3), (0.001, 1, 2), (0.002, 1, 2)], "row 2 has 4 values"),
])
def test_bad_torque_logs_are_one_line_errors(tmp_path, header, rows, message):
    path = _log(tmp_path, header, rows)
    duration = 1.002 if "without a sample" in message else 0.002
    with pytest.raises(PlantError) as info:
        read_torque_log(path, JOINTS, duration, max_gap_s=0.005, torque_limit=[10.0, 10.0])
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_good_log_reads_in_any_column_order_with_extra_columns(tmp_path):
    path = _log(tmp_path, ["tau_j2", "current", "t", "tau_j1"], [(r[2], 0.5, r[0], r[1]) for r in GOOD])
    t, tau, q, outside = read_torque_log(path, JOINTS, 0.002, max_gap_s=0.005)
    assert np.allclose(t, [0, 0.001, 0.002]) and np.allclose(tau[:, 0], [1.0, 1.1, 1.2]) and q is None
    assert outside == 0


def test_extra_columns_that_are_not_numbers_are_ignored(tmp_path):
    """The format says other columns are ignored: a controller's state text or a timestamp too."""
    path = _log(tmp_path, ["t", "tau_j1", "state", "tau_j2", "stamp"],
                [(r[0], r[1], "RUN", r[2], "2026-12-16T10:00") for r in GOOD])
    t, tau, _, _ = read_torque_log(path, JOINTS, 0.002, max_gap_s=0.005)
    assert np.allclose(tau[:, 1], [2.0, 2.1, 2.2])


def test_spreadsheet_quirks_are_read(tmp_path):
    """A byte-order mark, quoted names, CRLF and a trailing comma on every line."""
    target = tmp_path / "torques.csv"
    target.write_bytes(b'\xef\xbb\xbf"t","tau_j1","tau_j2",\r\n' +
                       b"".join(f"{r[0]},{r[1]},{r[2]},\r\n".encode() for r in GOOD))
    t, tau, _, _ = read_torque_log(str(target), JOINTS, 0.002, max_gap_s=0.005)
    assert np.allclose(t, [0, 0.001, 0.002]) and np.allclose(tau[:, 1], [2.0, 2.1, 2.2])


def test_samples_before_the_start_and_after_the_end_are_left_out(tmp_path):
    rows = [(-0.002, 5, 5), (-0.001, 5, 5), *GOOD, (0.004, 9, 9), (0.5, 9, 9)]
    t, tau, _, outside = read_torque_log(_log(tmp_path, ["t", "tau_j1", "tau_j2"], rows), JOINTS, 0.002,
                                         max_gap_s=0.005)
    assert outside == 4 and np.allclose(t, [0, 0.001, 0.002]) and tau.max() < 3


def test_a_log_of_another_trajectory_is_refused(robot, tmp_path):
    """Logged positions far from the reference: the log does not belong to this trajectory."""
    from topto.core.files import write_csv
    from topto.testing import demo_trajectory
    from topto_replay.plant import ReplayPlant

    trajectory = demo_trajectory(robot)
    plant = ReplayPlant(robot, exchange_dir=str(tmp_path))
    with pytest.raises(MeasurementPending):
        plant.execute(trajectory)
    ref = trajectory.sample(1e-3)
    write_csv(os.path.join(plant.run_folder(0), "torques.csv"),
              [("t", ref.t), ("tau", np.zeros_like(ref.q)), ("q", ref.q + 0.2)], robot.joint_names)
    with pytest.raises(PlantError, match="rad off the trajectory"):
        plant.execute(trajectory)


def test_replay_options_are_checked(robot):
    from topto_replay.plant import ReplayPlant

    with pytest.raises(ToptoError, match="needs a run directory"):
        ReplayPlant(robot)
    with pytest.raises(ToptoError, match="needs a run directory"):
        ReplayPlant(robot, exchange_dir="relative/folder")
    plant = ReplayPlant(robot, run_dir="/tmp/run", exchange_dir="shared")
    assert plant.folder == "/tmp/run/shared"
    with pytest.raises(ToptoError, match=r"max_gap_s must be a number in \(0, 1e\+07\) s"):
        ReplayPlant(robot, exchange_dir="/tmp/x", max_gap_s=0)


def test_a_relative_exchange_dir_is_found_by_resume_from_elsewhere(tmp_path):
    """exchange_dir relative to the run directory: resume and replay-answer from another
    folder find the same files."""
    run = tmp_path / "run"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    first = topto("plan", "--plant", "replay", "--plant-opt", "exchange_dir=cell", "--path", "line",
                  "--learner", "dp", "--max-interactions", "2", "--out", str(run))
    assert first.returncode == 3 and os.path.isfile(run / "cell" / "run-000" / "trajectory.csv")
    env = {k: v for k, v in os.environ.items() if k != "TOPTO_DISABLE_PLUGIN_AUTOLOAD"}
    for args in (["replay-answer", "../run"], ["plan", "--resume", "../run"]):
        proc = subprocess.run([sys.executable, "-m", "topto.app.cli", *args], capture_output=True, text=True,
                              env=env, cwd=elsewhere)
        assert proc.returncode in (0, 3), proc.stderr
    assert os.path.isfile(run / "cell" / "run-000" / "torques.csv")
    assert os.path.isfile(run / "cell" / "run-001" / "trajectory.csv") or "violation-free" in proc.stdout
    assert not os.path.exists(elsewhere / "cell")


def test_out_holding_another_run_is_refused_and_its_plan_kept(tmp_path):
    run = str(tmp_path / "run")
    topto("plan", "--plant", "replay", "--path", "line", "--learner", "dp", "--out", run)
    recorded = open(os.path.join(run, "plan.json")).read()
    for args in (["--torque-limit", "1,2,3"], ["--seed", "4"]):
        proc = topto("plan", "--plant", "replay", "--path", "line", "--learner", "dp", "--out", run, *args)
        assert proc.returncode == 2 and "holds runs of another configuration" in proc.stderr, proc.stderr
    assert open(os.path.join(run, "plan.json")).read() == recorded
    # The same configuration again is the same run: allowed (it waits for the same log).
    again = topto("plan", "--plant", "replay", "--path", "line", "--learner", "dp", "--out", run)
    assert again.returncode == 3
