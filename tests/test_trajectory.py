"""The time law of a grid path and its samples."""

from __future__ import annotations

import numpy as np
import pytest

from topto.core.trajectory import Trajectory
from topto.paths.spline import SplinePath


@pytest.fixture
def straight():
    s = np.linspace(0, 1, 7)
    return SplinePath(s, np.column_stack([2.0 * s, -s]), ["a", "b"], degree=1)


def test_constant_acceleration_profile(straight):
    """ṡ² linear in s (accelerate then brake at ±1/s²) gives the analytic T = 2·sqrt(2·0.5)."""
    s = np.linspace(0, 1, 101)
    sd = np.sqrt(2 * np.minimum(s, 1 - s))
    traj = Trajectory(straight, s, sd)
    assert np.allclose(traj.segment_sdd[:50], 1.0) and np.allclose(traj.segment_sdd[50:], -1.0)
    assert traj.duration == pytest.approx(2.0, rel=1e-12)


def test_samples_follow_the_law(straight):
    s = np.linspace(0, 1, 51)
    sd = np.sin(np.pi * s) + 0.0
    sd[0] = sd[-1] = 0.0
    sd[1:-1] = np.maximum(sd[1:-1], 1e-3)
    traj = Trajectory(straight, s, sd)
    smp = traj.sample(1e-3)
    assert smp.t[0] == 0 and smp.t[-1] >= traj.duration and smp.t[-2] < traj.duration
    assert smp.s[0] == 0 and smp.s[-1] == 1 and smp.sd[-1] == 0
    assert np.all(np.diff(smp.s) >= 0)
    # ṡ is the derivative of s, s̈ of ṡ (central differences, away from the knots).
    ds_dt = np.gradient(smp.s, smp.t)
    assert np.allclose(ds_dt[1:-2], smp.sd[1:-2], atol=2e-3)
    # Joint motion: q̇ = q' ṡ with q' = (2, −1).
    assert np.allclose(smp.qd, np.outer(smp.sd, [2.0, -1.0]))
    assert np.allclose(smp.qdd, np.outer(smp.sdd, [2.0, -1.0]))
    # Knot times: ṡ at each knot is reached at the knot's time.
    tk = traj.knot_times
    k = np.searchsorted(smp.t, tk[10])
    assert abs(smp.s[k] - s[10]) < 1e-3 * 2


def test_trajectory_validation(straight):
    s = np.linspace(0, 1, 5)
    with pytest.raises(ValueError):
        Trajectory(straight, s, np.array([0, 1, 0, 1, 0.0]))  # stops mid-path
    with pytest.raises(ValueError):
        Trajectory(straight, s, np.array([-0.5, 1, 1, 1, 0.0]))  # starts backwards
    with pytest.raises(ValueError):
        Trajectory(straight, s, np.array([0, 1, 1, 1, np.inf]))
    assert Trajectory(straight, s, np.array([0.5, 1, 1, 1, 0.0])).moving_ends     # starts moving: allowed
    with pytest.raises(ValueError):
        Trajectory(straight, s, np.array([0, 1, np.nan, 1, 0.0]))
    traj = Trajectory(straight, s, np.array([0, 1, 1, 1, 0.0]))
    with pytest.raises(ValueError):
        traj.sample(0.0)
    assert not traj.s.flags.writeable
