"""Property-based tests (hypothesis): the time law, the grid mapping, and every file reader
on arbitrary bytes — a reader answers with a one-line ToptoError or a valid result, never a
traceback."""

from __future__ import annotations

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from topto.errors import ToptoError  # noqa: E402
from topto.paths.spline import SplinePath  # noqa: E402
from topto.trajectory import Trajectory  # noqa: E402

# derandomize: the same examples on every run (CI must not find a new failure by chance).
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])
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


@SETTINGS
@given(st.binary(max_size=400), st.sampled_from([".csv", ".json"]))
def test_waypoint_files_of_any_bytes(tmp_path, data, suffix):
    from topto.paths.joint_file import read_waypoints

    target = tmp_path / f"waypoints{suffix}"
    target.write_bytes(data)
    try:
        names, s, q = read_waypoints(str(target))
    except ToptoError as exc:
        _one_line(exc)
        return
    assert q.ndim == 2 and np.all(np.isfinite(q))


@SETTINGS
@given(st.binary(max_size=400))
def test_mismatch_profiles_and_plan_files_of_any_bytes(tmp_path, data):
    from topto.config import load_config
    from topto.mismatch import load_profile

    target = tmp_path / "file.toml"
    target.write_bytes(data)
    for reader in (load_profile, load_config):
        try:
            reader(str(target))
        except ToptoError as exc:
            _one_line(exc)


@SETTINGS
@given(st.text(alphabet="t,au_j12.0-9e\n #\ufeff\"", max_size=300))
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
