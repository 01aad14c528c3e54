"""``topto plan --limits FILE``: joint limits from MoveIt's ``joint_limits.yaml`` or a TOML per joint."""

from __future__ import annotations

import json

import pytest
from conftest import one_line_error
from typer.testing import CliRunner

from topto.app.cli import app
from topto.robots import PAPER_ACCELERATION

runner = CliRunner()

#: topto6's joints (robot.joint_names).
JOINTS = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
VELOCITY = [2.0, 1.8, 2.2, 3.0, 3.1, 3.2]
ACCELERATION = [40.0, 35.0, None, 60.0, 61.0, 62.0]      # joint3: has_acceleration_limits: false
TORQUE = [100.0, 99.0, 30.0, 7.5, 6.0, 6.25]

MOVEIT = """\
# MoveIt 2 config/joint_limits.yaml, as the setup assistant writes it
default_velocity_scaling_factor: 0.1
default_acceleration_scaling_factor: 0.1
joint_limits:
""" + "".join(f"""\
  {j}:
    has_velocity_limits: true
    max_velocity: {v}
    has_acceleration_limits: {'false' if a is None else 'true'}
    max_acceleration: {0 if a is None else a}
    has_effort_limits: true
    max_effort: {t}
    has_jerk_limits: false
    has_position_limits: true
    min_position: -3.0
    max_position: 3.0
""" for j, v, a, t in zip(JOINTS, VELOCITY, ACCELERATION, TORQUE, strict=True))

TOML = "".join(f"[{j}]\nvelocity = {v}\ntorque = {t}\n"
               for j, v, t in zip(JOINTS, VELOCITY, TORQUE, strict=True))


def _plan(*args):
    return runner.invoke(app, ["plan", "--plant", "pinocchio", "--learner", "dp", "--grid", "60x40",
                               "--max-interactions", "1", "--no-figures", "--json", *args])


def _limits(out):
    summary = json.loads((out / "summary.json").read_text())["limits"]
    config = json.loads((out / "plan.json").read_text())["config"]
    return summary, {k: config[k] for k in ("velocity", "acceleration", "torque")}


def test_moveit_joint_limits_yaml(tmp_path):
    file = tmp_path / "joint_limits.yaml"
    file.write_text(MOVEIT)
    result = _plan("--limits", str(file), "--out", str(tmp_path / "run"))
    assert result.exit_code == 0, result.output
    summary, recorded = _limits(tmp_path / "run")
    acceleration = [PAPER_ACCELERATION[k] if a is None else a for k, a in enumerate(ACCELERATION)]
    assert acceleration[2] == 70                       # has_acceleration_limits: false: the robot's own
    assert summary == {"velocity": VELOCITY, "acceleration": acceleration, "torque": TORQUE}
    # plan.json holds the numbers, not the file: --resume needs it no more.
    assert recorded == summary
    assert json.loads(result.stdout)["limits"] == summary


def test_toml_limits_and_the_command_line_wins(tmp_path):
    file = tmp_path / "limits.toml"
    file.write_text(TOML)
    result = _plan("--limits", str(file), "--torque-limit", "90,90,30,7,6,6", "--out", str(tmp_path / "run"))
    assert result.exit_code == 0, result.output
    summary, recorded = _limits(tmp_path / "run")
    assert summary["velocity"] == VELOCITY                             # from the file
    assert summary["torque"] == [90, 90, 30, 7, 6, 6]                  # --torque-limit wins over the file
    assert summary["acceleration"] == list(PAPER_ACCELERATION)         # not in the file: the robot's default
    assert recorded == {"velocity": VELOCITY, "acceleration": None, "torque": [90, 90, 30, 7, 6, 6]}


@pytest.fixture
def captured(monkeypatch):
    """``topto plan``'s PlanConfig, without running it."""
    seen = []

    def fake_plan(config, **kwargs):
        seen.append(config)
        raise SystemExit(0)

    monkeypatch.setattr("topto.app.plan.plan", fake_plan)

    def run(*args):
        result = runner.invoke(app, ["plan", *args, "--no-figures"])
        assert seen, result.output
        return seen.pop()

    return run


def test_the_file_wins_over_config_and_fills_from_it(tmp_path, captured):
    """--limits is on the command line: it wins over --config's [limits]; a joint it leaves
    without a limit keeps the config's value for that joint."""
    (tmp_path / "cell.toml").write_text("[limits]\nacceleration = [10, 11, 12, 13, 14, 15]\n"
                                        "velocity = [1, 1, 1, 1, 1, 1]\n")
    (tmp_path / "joint_limits.yaml").write_text(MOVEIT)
    config = captured("--config", str(tmp_path / "cell.toml"), "--limits", str(tmp_path / "joint_limits.yaml"),
                      "--acc-limit", "5,5,5,5,5,5")
    assert config.acceleration == [5] * 6 and config.velocity == VELOCITY and config.torque == TORQUE
    config = captured("--config", str(tmp_path / "cell.toml"), "--limits", str(tmp_path / "joint_limits.yaml"))
    assert config.acceleration == [40, 35, 12, 60, 61, 62]


def test_the_fingers_a_robot_locks_are_ignored(tmp_path):
    """MoveIt's Panda file lists panda_finger_joint1/2, which topto's panda locks."""
    from topto.app.limits_file import limits_for_robot
    from topto.robots.robot import load_robot

    robot = load_robot("panda")
    names = [*robot.joint_names, "panda_finger_joint1", "panda_finger_joint2"]
    text = "joint_limits:\n" + "".join(f"  {j}:\n    has_velocity_limits: true\n    max_velocity: 2.1750\n"
                                       f"    has_acceleration_limits: false\n    max_acceleration: 0\n"
                                       for j in names)
    file = tmp_path / "joint_limits.yml"
    file.write_text(text)
    assert limits_for_robot(str(file), robot) == {"velocity": [2.175] * 7}


def _without(text: str, joint: str) -> str:
    lines = text.splitlines(keepends=True)
    start = lines.index(f"  {joint}:\n")
    end = next((k for k in range(start + 1, len(lines)) if not lines[k].startswith("    ")), len(lines))
    return "".join(lines[:start] + lines[end:])


@pytest.mark.parametrize("name, text, fragments", [
    ("limits.yaml", _without(_without(MOVEIT, "joint5"), "joint6"),
     ["limits.yaml: no limits for joint5, joint6 (the robot's joints: joint1, joint2"]),
    ("limits.yaml", MOVEIT.replace("  joint6:", "  joint7:"), ["joint7 is not a joint of robot topto6"]),
    ("limits.yaml", MOVEIT.replace("max_velocity: 2.0", "max_velocity: -2.0"),
     ["joint_limits.joint1.max_velocity must be a number > 0 rad/s, got -2.0"]),
    ("limits.yaml", MOVEIT.replace("max_effort: 30.0", "max_effort: true"),
     ["joint_limits.joint3.max_effort must be a number > 0 N·m, got True"]),
    ("limits.yaml", MOVEIT.replace("max_effort: 30.0", "max_effort: .nan"), ["max_effort must be a number > 0"]),
    ("limits.yaml", MOVEIT.replace("has_effort_limits: true", "has_effort_limits: 1", 1),
     ["joint1.has_effort_limits must be true or false, got 1"]),
    ("limits.yaml", MOVEIT.replace("    max_velocity: 2.0\n", ""),
     ["joint_limits.joint1: has_velocity_limits: true and no max_velocity"]),
    ("limits.yaml", MOVEIT.replace("    has_velocity_limits: true\n", "", 1),
     ["gives max_velocity without has_velocity_limits: true"]),
    ("limits.yaml", MOVEIT.replace("max_effort: 30.0", "max_efort: 30.0"), ["unknown key 'max_efort'"]),
    ("limits.yaml", MOVEIT + "  joint1:\n    has_velocity_limits: false\n",
     ["'joint1' is given twice in one mapping (again at line"]),
    ("limits.yaml", "joint_limits:\n  joint1: [1, 2\n", ["malformed YAML", "line 3"]),
    ("limits.yaml", "[" * 5000 + "]" * 5000 + "\n", ["malformed YAML"]),
    ("limits.yaml", MOVEIT + "cartesian_limits:\n  max_trans_vel: 1\n", ["unknown top-level key 'cartesian_limits'"]),
    ("limits.yaml", "joint1:\n  has_velocity_limits: true\n  max_velocity: 1\n",
     ["unknown top-level key 'joint1'", "joint_limits:"]),
    ("limits.yaml", "!!python/object/apply:builtins.print ['built']\n",
     ["the tag 'tag:yaml.org,2002:python/object/apply:builtins.print' at line 1, column 1 is not plain YAML data"]),
    ("limits.yaml", "joint_limits: !!python/object:collections.OrderedDict {}\n", ["is not plain YAML data"]),
    ("limits.yaml", "", ["not a MoveIt joint_limits.yaml", "an empty file"]),
    ("limits.yaml", "default_velocity_scaling_factor: 0.1\n", ["no 'joint_limits:' mapping"]),
    ("limits.toml", TOML.replace("[joint2]\nvelocity = 1.8", "[joint2]\nvelocity = 0"),
     ["limits.toml: joint2.velocity must be a number > 0 rad/s, got 0"]),
    ("limits.toml", TOML.replace("torque = 30.0", "torque = true"),
     ["joint3.torque must be a number > 0 N·m, got True"]),
    ("limits.toml", TOML + "[joint9]\nvelocity = 1\n", ["joint9 is not a joint of robot topto6"]),
    ("limits.toml", TOML.replace("[joint4]\nvelocity", "[joint4]\nvelocty"), ["[joint4] has unknown limit 'velocty'"]),
    ("limits.toml", "joint1 = 2.0\n" + TOML.split("[joint2]")[1], ["'joint1' must be a table"]),
    ("limits.toml", "[joint1\n", ["malformed TOML"]),
    ("limits.json", "{}", ["give MoveIt's joint_limits.yaml (.yaml, .yml) or a .toml"]),
])
def test_bad_limits_files_are_one_line(tmp_path, name, text, fragments):
    file = tmp_path / name
    file.write_text(text)
    result = _plan("--limits", str(file), "--out", str(tmp_path / "run"))
    one_line_error(result, *fragments)
    assert not (tmp_path / "run").exists()


def test_limits_file_missing_empty_or_with_resume(tmp_path):
    one_line_error(_plan("--limits", str(tmp_path / "none.yaml")), "limits file not found")
    one_line_error(_plan("--limits", " "), "--limits needs a file name")
    one_line_error(runner.invoke(app, ["plan", "--resume", str(tmp_path), "--limits", "x.yaml"]),
                    "--resume continues a run with its own configuration: drop --limits")


def test_limits_from_joint_limits_yaml_hold_in_the_ros2_export(tmp_path):
    """The round trip a MoveIt user makes: limits from their joint_limits.yaml, the plan, and the
    exported JointTrajectory at 500 Hz read back within those limits, under the YAML's joint names."""
    import yaml

    file = tmp_path / "joint_limits.yaml"
    file.write_text(MOVEIT)
    result = _plan("--limits", str(file), "--out", str(tmp_path / "run"))
    assert result.exit_code == 0, result.output
    target = tmp_path / "traj.json"
    exported = runner.invoke(app, ["export", str(tmp_path / "run"), "--format", "ros2-json", "--rate", "500",
                                   "-o", str(target)])
    assert exported.exit_code == 0, exported.output
    limits = yaml.safe_load(MOVEIT)["joint_limits"]
    message = json.loads(target.read_text())
    assert message["joint_names"] == list(limits)
    stamps = [p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"] for p in message["points"]]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    for point in message["points"]:
        for name, v, a in zip(message["joint_names"], point["velocities"], point["accelerations"], strict=True):
            assert abs(v) <= limits[name]["max_velocity"] * (1 + 1e-9)
            if limits[name]["has_acceleration_limits"]:
                assert abs(a) <= limits[name]["max_acceleration"] * (1 + 1e-9)
