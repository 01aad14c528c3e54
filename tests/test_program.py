"""Robot programs: moves from waypoint files run as one path, passing each junction without stopping."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from conftest import one_line_error
from typer.testing import CliRunner

from topto.app.cli import app
from topto.core.errors import PathError
from topto.paths.program import junction_records, program_files, program_path

runner = CliRunner()
PROGRAM = os.path.join(os.path.dirname(__file__), os.pardir, "examples", "programs", "pick_place")


def test_a_program_is_one_smooth_path_through_every_move(robot):
    path = program_path(robot, PROGRAM)
    assert path.parts == ("1_approach.csv", "2_transfer.csv", "3_retract.csv")
    assert path.bounds[0] == 0.0 and path.bounds[-1] == 1.0 and path.junctions.size == 2
    # Each move's waypoints lie on the program's path, its junction waypoint at the junction's s.
    for name, start in zip(path.parts, path.bounds[:-1], strict=True):
        first = np.genfromtxt(os.path.join(PROGRAM, name), delimiter=",", skip_header=1)[0]
        np.testing.assert_allclose(path.q(start)[0], first, atol=1e-12)
    # q″ is continuous across a junction: the time law needs no stop there.
    for at in path.junctions:
        before, after = path.ddq(at - 1e-7)[0], path.ddq(at + 1e-7)[0]
        np.testing.assert_allclose(before, after, atol=1e-4 * np.abs(before).max())


def test_a_folder_runs_its_files_in_the_order_of_their_names_numbers_as_numbers(tmp_path):
    for name, target in (("1_approach.csv", "10_c.csv"), ("2_transfer.csv", "2_b.csv")):
        shutil.copy(os.path.join(PROGRAM, name), tmp_path / target)
    (tmp_path / "notes.txt").write_text("not a move\n")
    (tmp_path / "old.csv").mkdir()                      # a folder named like a file: not a move
    assert [os.path.basename(f) for f in program_files(str(tmp_path))] == ["2_b.csv", "10_c.csv"]


def test_a_toml_program_lists_its_moves_relative_to_itself(tmp_path):
    for name in ("1_approach.csv", "2_transfer.csv"):
        shutil.copy(os.path.join(PROGRAM, name), tmp_path / name)
    (tmp_path / "program.toml").write_text('paths = ["2_transfer.csv", "1_approach.csv"]\n')
    assert [os.path.basename(f) for f in program_files(str(tmp_path / "program.toml"))] == \
        ["2_transfer.csv", "1_approach.csv"]


@pytest.mark.parametrize("toml, fragment", [
    ('paths = ["1_approach.csv"]\n', "a program needs at least 2 waypoint files"),
    ('moves = ["1_approach.csv", "2_transfer.csv"]\n', "unknown key 'moves'"),
    ("paths = [1, 2]\n", "'paths' must be a list of waypoint file names"),
    ('paths = ["1_approach.csv", "3_retract.csv"]\n', "3_retract.csv starts 1.2 rad from where 1_approach.csv ends"),
    ('paths = ["1_approach.csv", "missing.csv"]\n', "missing.csv"),
])
def test_a_bad_program_is_one_line(tmp_path, robot, toml, fragment):
    for name in ("1_approach.csv", "3_retract.csv"):
        shutil.copy(os.path.join(PROGRAM, name), tmp_path / name)
    file = tmp_path / "program.toml"
    file.write_text(toml)
    with pytest.raises(PathError, match=None) as caught:
        program_path(robot, str(file))
    assert fragment in str(caught.value) and "\n" not in str(caught.value)
    result = runner.invoke(app, ["plan", "--plant", "pinocchio", "--path", str(file), "--no-figures",
                                 "--out", str(tmp_path / "run"), "--max-interactions", "1"])
    one_line_error(result, fragment, status=None)


def test_junction_records_give_each_moves_own_boundary_velocity(robot):
    from topto.core.constraints import KinematicConstraints
    from topto.core.topp import time_optimal
    from topto.robots import PAPER_ACCELERATION

    path = program_path(robot, PROGRAM)
    law = time_optimal(KinematicConstraints(path, robot.velocity, PAPER_ACCELERATION), path)
    records = junction_records(path, law)
    width = np.diff(path.bounds)
    for k, record in enumerate(records):
        assert record["sd"] > 0.5
        assert record["sd_end_of_move"] == pytest.approx(record["sd"] / width[k])
        assert record["sd_start_of_next"] == pytest.approx(record["sd"] / width[k + 1])
        np.testing.assert_allclose(record["qd"], path.dq(record["s"])[0] * record["sd"])


@pytest.mark.slow
@pytest.mark.parametrize("jerk", [False, True])
def test_a_three_move_program_runs_on_mujoco_without_stopping_or_exceeding_a_limit(tmp_path, jerk):
    """The issue's bar: three moves with nonzero junction velocities, end to end on MuJoCo."""
    from topto.robots import PAPER_ACCELERATION

    out = tmp_path / "run"
    extra = ["--jerk-limit", ",".join(f"{100 * a:g}" for a in PAPER_ACCELERATION)] if jerk else []
    result = runner.invoke(app, ["plan", "--plant", "mujoco", "--path", PROGRAM, "--no-figures", "--out", str(out),
                                 *extra])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["final"]["status"] == "violation-free"
    final = summary["interactions"][-1]
    assert final["violations"] == 0 and max(final["max_torque_ratio"]) <= 1.0
    exported = runner.invoke(app, ["export", str(out), "--format", "csv", "-o", str(tmp_path / "program.csv")])
    assert exported.exit_code == 0, exported.output            # the program rebuilt from its folder
    speeds = [j["sd"] for j in summary["program"]["junctions"]]
    assert len(speeds) == 2 and min(speeds) > 0.5, speeds
    data = np.genfromtxt(out / "interactions" / f"{final['k']:03d}" / "trajectory.csv", delimiter=",", names=True)
    qd = np.column_stack([data[f"qd_joint{j}"] for j in range(1, 7)])
    qdd = np.column_stack([data[f"qdd_joint{j}"] for j in range(1, 7)])
    limits = summary["limits"]
    assert np.max(np.abs(qd) / limits["velocity"]) <= 1.0 and np.max(np.abs(qdd) / limits["acceleration"]) <= 1.0
    # Never at rest between the start and the end: the arm does not stop at a junction.
    moving = (data["t"] > 0.05) & (data["t"] < data["t"][-1] - 0.05)
    assert np.min(data["sd"][moving]) > 0.1
