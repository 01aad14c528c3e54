"""Paths: IK accuracy, derivatives against finite differences, waypoint files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from topto.core.errors import PathError
from topto.paths.cartesian import TOOL_DOWN, line
from topto.paths.joint_file import joint_path


@pytest.mark.parametrize("name", ["line_path", "cosine_path"])
def test_ik_follows_the_cartesian_path(name, request):
    path = request.getfixturevalue(name)
    s = np.random.default_rng(0).uniform(0, 1, 300)   # between the IK samples too
    assert path.tool_error(s).max() < 1e-6
    # Orientation stays fixed: tool pointing down.
    for q in path.q(s[:20]):
        _, rot = path.robot.fk(q)
        assert np.allclose(rot, TOOL_DOWN, atol=1e-6)


def _check_derivatives(path):
    s = np.linspace(0.02, 0.98, 40)
    h = 1e-5
    q, dq, ddq = path.derivatives(s)
    qp, qm = path.q(s + h), path.q(s - h)
    assert np.allclose(dq, (qp - qm) / (2 * h), rtol=1e-5, atol=1e-6)
    dqp, dqm = path.dq(s + h), path.dq(s - h)
    assert np.allclose(ddq, (dqp - dqm) / (2 * h), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("name", ["line_path", "cosine_path", "small_path"])
def test_derivatives_match_finite_differences(name, request):
    _check_derivatives(request.getfixturevalue(name))


def test_unreachable_point_names_s_and_point(robot):
    with pytest.raises(PathError, match=r"s=0\.\d+ \(x=.* mm\) is unreachable"):
        line(robot, start=(0.3, 0.0, 0.2), end=(1.5, 0.0, 0.2), samples=101)


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_joint_csv_with_header_and_s(robot, tmp_path):
    names = ",".join(robot.joint_names)
    rows = "\n".join(",".join([f"{s:.2f}"] + [f"{0.1 * k * s:.4f}" for k in range(6)])
                     for s in np.linspace(0, 1, 8))
    path = joint_path(robot, _write(tmp_path, "p.csv", f"s,{names}\n{rows}\n"))
    assert path.dof == 6 and path.joint_names == robot.joint_names
    assert np.allclose(path.q([1.0])[0], [0.1 * k for k in range(6)])
    _check_derivatives(path)


def test_joint_json_reorders_named_columns(robot, tmp_path):
    names = list(reversed(robot.joint_names))
    q = [[0.0] * 6, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]]
    file = _write(tmp_path, "p.json", json.dumps({"joint_names": names, "q": q}))
    path = joint_path(robot, file)
    assert np.allclose(path.q([1.0])[0], q[-1][::-1])


@pytest.mark.parametrize("text, match", [
    ("0,0,0,0,0,0\n", "at least 2 waypoints"),
    ("0,0,0,0,0,0\n0.1,nan,0,0,0,0\n", "NaN"),
    ("0,0,0,0,0\n0.1,0.1,0,0,0\n", "5 joints"),
    ("s,a,b,c,d,e,f\n0,0,0,0,0,0,0\n0.5,1,0,0,0,0,0\n0.4,2,0,0,0,0,0\n", "do not name the robot.s joints"),
    ("0,0,0,0,0,0\n0,x,0,0,0,0\n", "not a number"),
    ("0,0,0,0,0,0\n0,0,0\n", "line 2 has 3 values"),
])
def test_bad_joint_files_are_refused(robot, tmp_path, text, match):
    with pytest.raises(PathError, match=match):
        joint_path(robot, _write(tmp_path, "bad.csv", text))


def test_a_header_that_is_not_joint_names_is_not_quoted_back(robot, tmp_path):
    """A link to a system file given by mistake must not have its first line printed."""
    text = "root:x:0:0:root,/root,/bin/bash\n0,1,2\n1,2,3\n"
    with pytest.raises(PathError) as info:
        joint_path(robot, _write(tmp_path, "secret.csv", text))
    assert "do not name the robot's joints" in str(info.value) and "missing: joint1" in str(info.value)
    assert "root" not in str(info.value) and "bash" not in str(info.value)


def test_non_monotone_s_is_refused(robot, tmp_path):
    names = ",".join(robot.joint_names)
    text = f"s,{names}\n0,0,0,0,0,0,0\n0.5,0.1,0,0,0,0,0\n0.4,0.2,0,0,0,0,0\n"
    with pytest.raises(PathError, match="s must increase strictly"):
        joint_path(robot, _write(tmp_path, "bad.csv", text))


def test_malformed_json_and_missing_file(robot, tmp_path):
    with pytest.raises(PathError, match="malformed JSON"):
        joint_path(robot, _write(tmp_path, "bad.json", "{not json"))
    with pytest.raises(PathError, match="not found"):
        joint_path(robot, str(tmp_path / "missing.csv"))
