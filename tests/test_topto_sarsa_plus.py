"""topto-sarsa-plus (issue 8): the grid optimum, relearning that keeps what it learnt, and a
clear answer when no trajectory exists."""

from __future__ import annotations

import numpy as np
import pytest

from topto.core.constraints import KinematicConstraints
from topto.core.errors import ConfigError, LearningError
from topto.core.problem import build_problem
from topto.learners.dp import DPLearner
from topto.learners.topto_sarsa_plus import ToptoSarsaPlusLearner

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@pytest.fixture(scope="module")
def small_constraints_factory(small_path):
    """The small path's constraints with its limits scaled."""
    return lambda velocity, acceleration: KinematicConstraints(
        small_path, np.array([2.0, 2.0, 2.0]) * velocity, np.array([10.0, 8.0, 5.0]) * acceleration)


@pytest.mark.parametrize("case", ["line", "cosine", "small"])
def test_it_finds_the_grid_optimum(case, request):
    problem = request.getfixturevalue(f"{case}_problem")
    plus, dp = ToptoSarsaPlusLearner().learn(problem), DPLearner().learn(problem)
    assert plus.T == pytest.approx(dp.T, rel=1e-12)          # the issue asks for 0.2%
    assert plus.status == "converged" and plus.episodes >= 1
    # A legal path: (0, 0) to (N−1, 0), each step an action in range, every state feasible.
    p = plus.path
    assert p[0] == 0 and p[-1] == 0 and problem.feasible[np.arange(p.size), p].all()
    assert np.all((p[1:] >= problem.actions.lo[np.arange(p.size - 1), p[:-1]])
                  & (p[1:] <= problem.actions.hi[np.arange(p.size - 1), p[:-1]]))


def test_relearning_keeps_its_dead_ends_and_avoids_every_mark(line_problem):
    learner = ToptoSarsaPlusLearner()
    first = learner.learn(line_problem)
    rng = np.random.default_rng(3)
    problem, learned = line_problem, first
    for _ in range(5):                      # mark some states of each path, as step 2 does
        p = learned.path
        columns = rng.choice(np.arange(5, p.size - 5), size=6, replace=False)
        marks = np.zeros(problem.grid.shape, bool)
        marks[columns, p[columns]] = True
        problem = problem.with_marked(marks)
        learned = learner.learn(problem, state=learned.state)
        assert not problem.marked[np.arange(learned.path.size), learned.path].any()
        assert learned.T == pytest.approx(DPLearner().learn(problem).T, rel=1e-12)
    assert learned.T > first.T


def test_a_state_from_another_grid_or_learner_is_refused(line_problem, small_problem):
    state = ToptoSarsaPlusLearner().learn(small_problem).state
    with pytest.raises(ConfigError, match="another grid"):
        ToptoSarsaPlusLearner().learn(line_problem, state=state)
    with pytest.raises(ConfigError, match="another learner"):
        ToptoSarsaPlusLearner().learn(line_problem, state={"q": 1})


def test_a_problem_with_states_feasible_again_starts_afresh(small_problem):
    learner = ToptoSarsaPlusLearner()
    marks = np.zeros(small_problem.grid.shape, bool)
    first = learner.learn(small_problem)
    marks[10:20, :] = np.arange(small_problem.grid.m) > 3
    marked = learner.learn(small_problem.with_marked(marks), state=first.state)
    again = learner.learn(small_problem, state=marked.state)
    assert again.T == pytest.approx(first.T, rel=1e-12)


def test_no_trajectory_says_where_the_reachable_set_ends(small_problem):
    marks = np.zeros(small_problem.grid.shape, bool)
    marks[20, 1:] = True                   # a wall across column 20
    problem = small_problem.with_marked(marks)
    with pytest.raises(LearningError, match=r"reachable set ends at column 19 of \d+ \(s = 0\.\d+\)"):
        ToptoSarsaPlusLearner().learn(problem)
    with pytest.raises(LearningError, match=r"reachable set ends at column 19 "):
        DPLearner().learn(problem)          # the same answer as dp's


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(150, 400), m=st.integers(20, 500), velocity=st.floats(0.2, 5.0),
       acceleration=st.floats(0.05, 5.0), holes=st.floats(0.0, 0.3), seed=st.integers(0, 2 ** 32 - 1))
def test_random_problems_give_the_grid_optimum_or_the_same_refusal(small_constraints_factory, n, m, velocity,
                                                                   acceleration, holes, seed):
    """Fine grids (≥ 150 columns), any limits, states knocked out at random: within the issue's
    0.2% of dp, or both refuse. (On coarse grids the highest next velocity may not grow with the
    current one, and the greedy path can be slower: up to 3% at 20 columns; see the module.)"""
    problem = build_problem(small_constraints_factory(velocity, acceleration), n, m)
    rng = np.random.default_rng(seed)
    problem = problem.with_marked(rng.random(problem.grid.shape) < holes)
    try:
        expected = DPLearner().learn(problem).T
    except LearningError:
        with pytest.raises(LearningError):
            ToptoSarsaPlusLearner().learn(problem)
        return
    assert ToptoSarsaPlusLearner().learn(problem).T == pytest.approx(expected, rel=2e-3)


def test_the_greedy_plugin_says_where_the_reachable_set_ends_too(small_problem):
    greedy = pytest.importorskip("topto_greedy.learner")
    marks = np.zeros(small_problem.grid.shape, bool)
    marks[20, 1:] = True
    learner = next(v for v in vars(greedy).values() if isinstance(v, type) and getattr(v, "name", "") == "greedy")
    with pytest.raises(LearningError, match=r"greedy: no trajectory reaches .* ends at column 19 "):
        learner().learn(small_problem.with_marked(marks))
