"""Property-based tests (hypothesis): the time law, the grid mapping, and every file reader
on arbitrary bytes and on text shaped like its format — a reader answers with a one-line
ToptoError or a valid result, never a traceback (issue 7: at least 500 examples a reader)."""

from __future__ import annotations

import json

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from topto.core.errors import ToptoError  # noqa: E402
from topto.core.trajectory import Trajectory  # noqa: E402
from topto.paths.spline import SplinePath  # noqa: E402

# derandomize: the same examples on every run (CI must not find a new failure by chance).
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
#: Every file reader: the issue's bar of 500 examples (inputs kept small to keep it fast).
READER = settings(SETTINGS, max_examples=500, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                      HealthCheck.too_slow])
PATH = SplinePath(np.linspace(0, 1, 6), np.column_stack([np.linspace(0, 1, 6), np.sin(np.linspace(0, 3, 6))]),
                  ["a", "b"])


@st.composite
def time_laws(draw):
    n = draw(st.integers(3, 30))
    interior = draw(st.lists(st.floats(0.05, 5.0), min_size=n - 2, max_size=n - 2))
    return Trajectory(PATH, np.linspace(0, 1, n), np.r_[0.0, interior, 0.0])


@SETTINGS
@given(time_laws())
def test_the_time_law_is_consistent(trajectory):
    """Segment times sum to the duration; s(t) is monotone, hits every column at its time;
    ṡ and s̈ at sample points match the constant-s̈ law."""
    dt = trajectory.segment_dt
    assert np.all(dt > 0) and trajectory.duration == pytest.approx(dt.sum(), rel=1e-12)
    starts = np.r_[0.0, np.cumsum(dt)[:-1]]
    at = trajectory.at(np.linspace(0, trajectory.duration, 200))
    assert np.all(np.diff(at.s) >= -1e-12) and at.s[0] == 0.0 and at.s[-1] == pytest.approx(1.0)
    columns = trajectory.at(starts)
    assert np.allclose(columns.s, trajectory.s[:-1], atol=1e-9)
    assert np.allclose(columns.sd, trajectory.sd[:-1], atol=1e-9)
    # Inside the trajectory s̈ is its segment's (at t = T exactly the arm may already be at rest).
    assert np.allclose(at.sdd[:-1], trajectory.segment_sdd[at.segment[:-1]])


@SETTINGS
@given(time_laws(), st.lists(st.floats(0.0, 1.0), min_size=1, max_size=50))
def test_every_time_maps_to_the_segment_that_holds_it(trajectory, fractions):
    t = np.sort(np.asarray(fractions)) * trajectory.duration
    segment = trajectory.segment_at(t)
    ends = np.cumsum(trajectory.segment_dt)
    starts = ends - trajectory.segment_dt
    assert np.all((segment >= 0) & (segment < trajectory.s.size - 1)) and np.all(np.diff(segment) >= 0)
    assert np.all(t >= starts[segment] - 1e-9) and np.all(t <= ends[segment] + 1e-9)


def _one_line(exc):
    assert isinstance(exc, ToptoError) and "\n" not in str(exc) and str(exc).strip()


#: Text that looks like a waypoint file (numbers, separators, NaN, JSON brackets, a header),
#: and rows of 5–7 joint values under an optional header, which often make a path.
WAYPOINT_TEXT = st.text(alphabet="0123456789.,-e\n s[]{}\"q:naNIfjoint", max_size=200)
_HEADERS = {5: [""], 6: ["", "joint6,joint5,joint4,joint3,joint2,joint1\n"],
            7: ["s,joint1,joint2,joint3,joint4,joint5,joint6\n", "s,a,b,c,d,e,f\n"]}
_BAD = st.sampled_from(["3", "nan", "inf", "1e308", "", "x", "0.1,0.2"])


@st.composite
def _waypoint_rows(draw, width):
    """Rows of joint values in [rad] (the same row twice, s backwards… by chance), at most one cell bad."""
    cells = draw(st.lists(st.lists(st.sampled_from(["0", "0.1", "-0.25", "0.5", "0.3", "-0.6"]),
                                   min_size=width, max_size=width), min_size=2, max_size=7))
    if cells and draw(st.booleans()):
        k, j = draw(st.integers(0, len(cells) - 1)), draw(st.integers(0, width - 1))
        cells[k][j] = draw(_BAD)
    return draw(st.sampled_from(_HEADERS[width])) + "\n".join(",".join(row) for row in cells)


WAYPOINT_ROWS = st.integers(5, 7).flatmap(_waypoint_rows)


@READER
@given(st.one_of(st.binary(max_size=300), WAYPOINT_TEXT.map(str.encode), WAYPOINT_ROWS.map(str.encode)),
       st.sampled_from([".csv", ".json"]))
def test_waypoint_files_of_any_bytes(tmp_path, robot, data, suffix):
    """The raw reader, then the whole path reader (joint count, s, limits, spline) on topto6."""
    from topto.paths.joint_file import joint_path, read_waypoints

    target = tmp_path / f"waypoints{suffix}"
    target.write_bytes(data)
    try:
        names, s, q = read_waypoints(str(target))
    except ToptoError as exc:
        _one_line(exc)
        return
    assert q.ndim == 2 and np.all(np.isfinite(q))
    try:
        path = joint_path(robot, str(target))
    except ToptoError as exc:
        _one_line(exc)
        return
    assert path.dof == robot.dof and np.all(np.isfinite(path.q([0.0, 0.5, 1.0])))


#: TOML lines of the keys the two TOML readers know, with values of every kind.
TOML_KEYS = st.sampled_from(["payload", "payload_offset", "mass_error", "coulomb_nm", "bias_nm", "seed", "based_on",
                             "name", "description", "mismatch", "robot", "path", "grid", "episodes",
                             "control_period", "control-period", "baselines", "limits", "learner_options",
                             "torque_margin", "torque_filter", "unknown"])
TOML_VALUES = st.sampled_from(["1", "-1", "0", "2.5", "1e400", "nan", "-inf", "true", "'default'", "'x'", '"350x500"',
                               "[1, 2]", "[0, 0, 0.05]", "[]", "[1, 'a']", "[[1]]", "{a = 1}", "{torque = [1, 2]}",
                               "1979-05-27", "99999999999999999999", "'nowhere/x.toml'"])
_TABLE = st.tuples(st.sampled_from(["mismatch", "limits", "learner_options", "plant_options"]),
                   st.dictionaries(st.sampled_from(["velocity", "torque", "jerk", "payload", "epsilon", "seed"]),
                                   TOML_VALUES, max_size=3))


def _toml(top, tables):
    lines = [f"{k} = {v}" for k, v in top.items()]
    for name, body in dict(tables).items():
        lines += [f"[{name}]", *(f"{k} = {v}" for k, v in body.items())]
    return "\n".join(lines) + "\n"


TOML_TEXT = st.builds(_toml, st.dictionaries(TOML_KEYS, TOML_VALUES, max_size=5), st.lists(_TABLE, max_size=2))


@READER
@given(st.one_of(st.binary(max_size=300), TOML_TEXT.map(str.encode)))
def test_mismatch_profiles_and_plan_files_of_any_bytes(tmp_path, data):
    from topto.app.config import load_config
    from topto.plants.mismatch import load_profile

    target = tmp_path / "file.toml"
    target.write_bytes(data)
    for reader in (load_profile, load_config):
        try:
            reader(str(target))
        except ToptoError as exc:
            _one_line(exc)


@READER
@given(st.text(alphabet="t,au_j12.0-9e\n #\ufeff\"", max_size=200))
def test_torque_logs_of_any_text(tmp_path, text):
    replay = pytest.importorskip("topto_replay.log")
    target = tmp_path / "torques.csv"
    target.write_text(text, encoding="utf-8")
    try:
        t, tau, q, _ = replay.read_torque_log(str(target), ("j1", "j2"), 0.002, 0.005, [10.0, 10.0])
    except ToptoError as exc:
        _one_line(exc)
        return
    assert np.all(np.diff(t) > 0) and tau.shape == (t.size, 2)


#: URDF-like text: a robot of random elements and attributes, and a one-joint robot with
#: every value drawn (negative, zero, NaN, inf, words), which often loads.
_TAGS = st.sampled_from(["robot", "link", "joint", "parent", "child", "origin", "axis", "limit", "inertial", "mass",
                         "inertia", "mesh", "mimic"])
_ATTRS = st.sampled_from(["name", "type", "link", "xyz", "rpy", "value", "lower", "upper", "effort", "velocity",
                          "ixx", "izz", "filename"])
_VALUES = st.sampled_from(["a", "b", "j", "revolute", "prismatic", "fixed", "continuous", "floating", "0", "1", "-1",
                           "nan", "inf", "1e308", "0 0 1", "0 0 0", "0 0", "x y z", ""])


def _element(parts, children=""):
    tag, attrs = parts
    text = "".join(f' {k}="{v}"' for k, v in attrs.items())
    return f"<{tag}{text}>{children}</{tag}>" if children else f"<{tag}{text}/>"


_LEAF = st.tuples(_TAGS, st.dictionaries(_ATTRS, _VALUES, max_size=3)).map(_element)
_TREE = st.recursive(_LEAF, lambda kids: st.tuples(st.tuples(_TAGS, st.dictionaries(_ATTRS, _VALUES, max_size=3)),
                                                  st.lists(kids, max_size=3).map("".join))
                     .map(lambda pc: _element(*pc)), max_leaves=10)
_ONE_JOINT = ('<robot name="r"><link name="base"/><link name="l1"><inertial><mass value="{0}"/>'
              '<inertia ixx="{1}" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>'
              '<joint name="j1" type="{2}"><parent link="base"/><child link="l1"/><axis xyz="{3}"/>'
              '<limit lower="{4}" upper="{5}" effort="{6}" velocity="{7}"/></joint></robot>')
_ONE_JOINT_VALUES = [["1", "0", "-1", "nan"], ["1", "0", "-1"], ["revolute", "prismatic", "continuous", "fixed"],
                     ["0 0 1", "1 0 0", "0 0 0", "0 0", "nan 0 1"], ["-1", "0", "2", "nan", "-inf"], ["1", "0", "-2"],
                     ["10", "0", "-1", "inf"], ["1", "0", "-1", "nan"]]
URDF_TEXT = st.one_of(
    st.lists(_TREE, max_size=4).map(lambda xs: f'<robot name="r">{"".join(xs)}</robot>'),
    st.tuples(*map(st.sampled_from, _ONE_JOINT_VALUES)).map(lambda v: _ONE_JOINT.format(*v)),
    st.text(max_size=200))


@READER
@given(st.one_of(st.binary(max_size=200), URDF_TEXT.map(str.encode)))
def test_urdf_files_of_any_bytes(tmp_path, data):
    from topto.robots.robot import Robot

    target = tmp_path / "robot.urdf"
    target.write_bytes(data)
    try:
        robot = Robot(str(target))
    except ToptoError as exc:
        _one_line(exc)
        return
    assert robot.dof >= 1 and np.all(robot.position_lower <= robot.position_upper)


@READER
@given(st.binary(max_size=300))
def test_run_configurations_of_any_bytes(tmp_path, data):
    """``plan.json`` read by --resume."""
    from topto.app.plan import resume_config

    (tmp_path / "plan.json").write_bytes(data)
    try:
        resume_config(str(tmp_path))
    except ToptoError as exc:
        _one_line(exc)


_JSON = st.recursive(st.none() | st.booleans() | st.integers(-3, 10 ** 20) | st.floats() | st.text(max_size=6),
                     lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=6), kids, max_size=3),
                     max_leaves=5)


@READER
@given(st.data())
def test_run_configurations_of_any_fields(tmp_path, data):
    """A plan.json of this topto's schema with fields of any JSON type (a hand-edited one),
    read as ``topto plan --resume`` reads it: resume_config, then the check of every field."""
    import dataclasses

    from topto.app.config import check_plan_fields
    from topto.app.plan import PlanConfig, resume_config
    from topto.app.plan_record import PLAN_SCHEMA

    keys = st.sampled_from([f.name for f in dataclasses.fields(PlanConfig)])
    config = data.draw(st.dictionaries(keys, _JSON, max_size=4))
    (tmp_path / "plan.json").write_text(json.dumps({"schema": PLAN_SCHEMA, "config": config}))
    try:
        check_plan_fields(vars(resume_config(str(tmp_path))), "plan.json")
    except ToptoError as exc:
        _one_line(exc)


@READER
@given(st.one_of(st.binary(max_size=200), _JSON.map(lambda v: json.dumps(v).encode())))
def test_report_on_a_summary_of_any_bytes(tmp_path, data):
    """``topto report DIR``: figures drawn from its files, or one line."""
    import matplotlib.pyplot as plt
    from typer.testing import CliRunner

    from topto.app.cli import app

    (tmp_path / "summary.json").write_bytes(data)
    result = CliRunner().invoke(app, ["report", str(tmp_path)])
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == 0 or (result.exit_code == 2 and len(lines) == 1), (result.stderr, result.exception)
    assert plt.get_fignums() == [], "a figure half drawn from a damaged file was left open"
