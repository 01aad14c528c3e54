"""Kinematic constraints: MVC, pseudo-acceleration bounds, action ranges, limits at every sample."""

from __future__ import annotations

import numpy as np
import pytest

from topto.core.constraints import LIMIT_MARGIN, KinematicConstraints
from topto.core.errors import ConfigError
from topto.learners.dp import DPLearner
from topto.learners.topto_sarsa import ToptoSarsaLearner
from topto.robots import PAPER_ACCELERATION
from topto.runs.summary import kinematic_peaks

DENSE = np.linspace(0.0, 1.0, 257)


def _segment_ok(constraints, grid, i, j, jp, tol=1e-9):
    """Brute-force check of one action at 257 points of its segment, from eq. (9) directly."""
    ds = grid.ds
    x0, x1 = grid.sd[j] ** 2, grid.sd[jp] ** 2
    sdd = (x1 - x0) / (2 * ds)
    s = grid.s[i] + DENSE * ds
    _, dq, ddq = constraints.path.derivatives(np.clip(s, 0, 1))
    x = x0 + DENSE * (x1 - x0)
    qdd = dq * sdd + ddq * x[:, None]
    qd = np.abs(dq) * np.sqrt(x)[:, None]
    return (np.all(np.abs(qdd) <= constraints.acceleration * (1 + tol))
            and np.all(qd <= constraints.velocity * (1 + tol)))


def test_action_ranges_match_brute_force(small_problem, small_constraints):
    grid = small_problem.grid
    lo, hi = small_problem.actions.lo, small_problem.actions.hi
    rng = np.random.default_rng(1)
    checked = 0
    for i in rng.integers(0, grid.n - 1, 25):
        for j in rng.integers(0, grid.m, 8):
            for jp in range(lo[i, j], hi[i, j] + 1):
                assert _segment_ok(small_constraints, grid, i, j, jp), (i, j, jp)
                checked += 1
    assert checked > 100


def test_ranges_are_tight(small_problem, small_constraints):
    """The next index above each non-empty range is infeasible (rounding is inward, not lossy)."""
    grid = small_problem.grid
    lo, hi = small_problem.actions.lo, small_problem.actions.hi
    for i in range(0, grid.n - 1, 7):
        for j in range(0, grid.m, 5):
            if lo[i, j] <= hi[i, j] and hi[i, j] + 1 < grid.m:
                assert not _segment_ok(small_constraints, grid, i, j, hi[i, j] + 1, tol=-LIMIT_MARGIN)


def test_mvc_separates_feasible_states(small_constraints):
    s = np.linspace(0, 1, 50)
    mvc = small_constraints.mvc(s)
    lo, hi = small_constraints.accel_bounds(s, 0.999 * mvc)
    assert np.all(lo <= hi + 1e-9)
    lo, hi = small_constraints.accel_bounds(s, 1.001 * mvc)
    assert np.all(lo > hi)


def test_sign_of_dq_is_handled(small_constraints):
    """Where q'_a < 0 the bounds are swapped: s̈ bounds still contain the rest solution."""
    s = np.linspace(0, 1, 200)
    dq = small_constraints.path.dq(s)
    assert (dq[:, 0] < 0).any() and (dq[:, 0] > 0).any()
    lo, hi = small_constraints.accel_bounds(s, np.zeros_like(s))
    assert np.all(lo < 0) and np.all(hi > 0)
    # Check the acceleration at the bounds against eq. (9) directly.
    _, dq, ddq = small_constraints.path.derivatives(s)
    for bound in (lo, hi):
        qdd = dq * bound[:, None]
        assert np.all(np.abs(qdd) <= small_constraints.acceleration * (1 + 1e-9))


def test_joint_at_rest_is_a_state_constraint():
    """A joint with q' ≡ 0 but q'' ≠ 0 at a point bounds ṡ² by |q''| ṡ² ≤ a."""
    from topto.paths.spline import SplinePath

    s = np.linspace(0, 1, 11)
    path = SplinePath(s, np.column_stack([s, np.zeros_like(s)]), ["x", "y"], degree=3)
    c = KinematicConstraints(path, [1.0, 1.0], [2.0, 2.0])
    rows = c.rows(np.array([0.5]))
    assert rows.a[0, 1] == 0.0  # joint y does not move
    assert np.isclose(c.mvc([0.5])[0], 1.0)  # velocity of x: |q'| = 1 → ṡ ≤ 1


@pytest.mark.parametrize("case", ["line", "cosine"])
@pytest.mark.parametrize("learner", ["dp", "topto-sarsa"])
def test_limits_hold_at_every_control_sample(case, learner, request, robot):
    problem = request.getfixturevalue(f"{case}_problem")
    path = request.getfixturevalue(f"{case}_path")
    lrn = DPLearner() if learner == "dp" else ToptoSarsaLearner(seed=3)
    result = lrn.learn(problem)
    sample = result.trajectory(problem, path).sample(1e-3)
    peaks = kinematic_peaks(sample, robot.velocity, np.array(PAPER_ACCELERATION))
    assert peaks["velocity"].max() <= 1.0
    assert peaks["acceleration"].max() <= 1.0
    # The optimum actually uses the limits (otherwise the test would be vacuous).
    assert max(peaks["velocity"].max(), peaks["acceleration"].max()) > 0.98
    assert np.all(sample.q >= robot.position_lower) and np.all(sample.q <= robot.position_upper)


@pytest.mark.parametrize("values", [[1, 2], [1, 2, 0], [1, -2, 3], [1, float("nan"), 3]])
def test_bad_limits_are_refused(small_path, values):
    with pytest.raises(ConfigError):
        KinematicConstraints(small_path, values, [1, 2, 3])


@pytest.mark.parametrize("case, grid", [("cosine", (10, 500)), ("cosine", (40, 500)),
                                        ("cosine", (60, 2000)), ("line", (10, 500)),
                                        ("line", (30, 2000))])
def test_limits_hold_on_coarse_and_tall_grids(case, grid, request, robot):
    """Long segments on a curved path: the adaptive checks keep every sample inside."""
    from topto.core.problem import build_problem

    path = request.getfixturevalue(f"{case}_path")
    c = KinematicConstraints(path, robot.velocity, PAPER_ACCELERATION)
    problem = build_problem(c, *grid)
    sample = DPLearner().learn(problem).trajectory(problem, path).sample(1e-3)
    peaks = kinematic_peaks(sample, c.velocity, c.acceleration)
    assert max(peaks["velocity"].max(), peaks["acceleration"].max()) <= 1.0


@pytest.mark.parametrize("grid", [(50, 500), (100, 500), (350, 500)])
def test_limits_hold_on_a_zigzag_joint_spline(grid, robot):
    """A quintic spline through sharp joint-space corners varies fast between knots."""
    from topto.core.problem import build_problem
    from topto.paths.spline import SplinePath

    rng = np.random.default_rng(4)
    s = np.linspace(0, 1, 20)
    q = np.cumsum(rng.uniform(-0.25, 0.25, (20, 6)) * np.array([1, 1, 1, 0.5, 0.5, 0.5]), axis=0)
    path = SplinePath(s, q, robot.joint_names)
    c = KinematicConstraints(path, robot.velocity, PAPER_ACCELERATION)
    problem = build_problem(c, *grid)
    sample = DPLearner().learn(problem).trajectory(problem, path).sample(1e-3)
    peaks = kinematic_peaks(sample, c.velocity, c.acceleration)
    assert max(peaks["velocity"].max(), peaks["acceleration"].max()) <= 1.0
