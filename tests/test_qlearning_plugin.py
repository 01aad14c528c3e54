"""The ``q-learning`` plugin (plugins/topto-qlearning): quality, determinism, relearning, errors, CLI.

Skipped, saying why, when the plugin is not installed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("topto_qlearning", reason="plugins/topto-qlearning is not installed "
                                              "(pip install -e plugins/topto-qlearning)")

from topto.core.errors import ConfigError, LearningError
from topto.core.problem import build_problem
from topto.learners.dp import DPLearner
from topto_qlearning.learner import QLearner, QState


def _check_path(problem, result):
    """The path starts and ends at rest, takes allowed actions into feasible states, lasts T."""
    p, lo, hi = result.path, problem.actions.lo, problem.actions.hi
    n = problem.grid.n
    assert p.shape == (n,) and p[0] == 0 and p[-1] == 0
    for i in range(n - 1):
        assert lo[i, p[i]] <= p[i + 1] <= hi[i, p[i]], f"step {i} is not an allowed action"
        assert problem.feasible[i + 1, p[i + 1]], f"state ({i + 1}, {p[i + 1]}) is infeasible"
    sd = problem.grid.sd[p]
    assert result.T == pytest.approx(float(np.sum(2 * problem.grid.ds / (sd[1:] + sd[:-1]))), rel=1e-12)


@pytest.fixture(scope="module")
def medium_problem(small_constraints):
    return build_problem(small_constraints, 120, 100)


@pytest.mark.parametrize("which", ["small_problem", "medium_problem"])
def test_reaches_the_grid_optimum(which, request):
    problem = request.getfixturevalue(which)
    best = DPLearner().learn(problem).T
    result = QLearner(seed=0).learn(problem)
    _check_path(problem, result)
    assert result.status == "converged"
    assert best * (1 - 1e-9) <= result.T <= best * 1.01
    assert result.T == pytest.approx(best, rel=1e-5)       # optimistic start + α = γ = 1: the optimum
    assert result.first_success_episode is not None and result.first_success_s is not None
    assert 1 <= result.first_success_episode <= result.episodes
    assert result.successes >= 2 and result.history.shape == (min(result.successes, 10 ** 6), 2)
    assert np.all(np.diff(result.history[:, 0]) > 0) and result.history[:, 1].min() == result.T


def test_other_settings_still_learn(small_problem):
    best = DPLearner().learn(small_problem).T
    for params in ({"init": "zero"}, {"alpha": 0.5}, {"epsilon": 0.3, "seed": 4}, {"tolerance": 0.01}):
        result = QLearner(**params).learn(small_problem)
        _check_path(small_problem, result)
        assert result.status == "converged", params
        assert result.T <= best * 1.01, params


def test_line_case_within_2_percent_of_dp(line_problem):
    best = DPLearner().learn(line_problem).T
    result = QLearner(seed=1).learn(line_problem)
    assert result.status == "converged"
    assert result.T <= best * 1.02


def test_same_seed_same_result(small_problem):
    runs = [QLearner(epsilon=0.3, seed=s).learn(small_problem) for s in (7, 7, 8)]
    a, b, c = runs
    assert np.array_equal(a.path, b.path) and a.episodes == b.episodes
    assert np.array_equal(a.history, b.history)
    assert not np.array_equal(a.history, c.history)        # the seed does drive exploration


def test_relearn_after_marking_avoids_the_marked_state(small_problem):
    learner = QLearner(seed=0)
    first = learner.learn(small_problem)
    assert isinstance(first.state, QState)
    q_before = first.state.q.copy()
    column = small_problem.grid.n // 2
    marked = np.zeros(small_problem.grid.shape, bool)
    marked[column, first.path[column]] = True
    problem2 = small_problem.with_marked(marked)
    again = learner.learn(problem2, state=first.state)
    _check_path(problem2, again)
    assert again.path[column] != first.path[column]
    assert again.T == pytest.approx(DPLearner().learn(problem2).T, rel=1e-5)
    assert again.episodes < first.episodes                  # it continues from the learnt Q
    assert np.array_equal(first.state.q, q_before)          # ... without changing the saved state


def test_state_of_another_grid_is_refused(small_problem, small_constraints):
    state = QLearner().learn(small_problem).state
    other = build_problem(small_constraints, 50, 40)
    with pytest.raises(ConfigError, match="60x40 grid, this problem's is 50x40") as info:
        QLearner().learn(other, state=state)
    assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="not a q-learning state"):
        QLearner().learn(small_problem, state=object())


@pytest.mark.parametrize("params", [{"alpha": 0}, {"alpha": 1.5}, {"gamma": 0}, {"epsilon": -0.1},
                                    {"epsilon": "high"}, {"init": "pessimistic"}, {"patience": 1},
                                    {"tolerance": 1.0}, {"tolerance": 0.01, "gamma": 0.9},
                                    {"max_episodes": 0}, {"seed": -1}, {"alpha": float("nan")}])
def test_bad_parameters_raise_one_line(params):
    with pytest.raises(ConfigError) as info:
        QLearner(**params)
    message = str(info.value)
    assert message.startswith("q-learning ") and "\n" not in message


def test_params_are_json_ready():
    params = QLearner(alpha=0.9, seed=3).params()
    assert json.loads(json.dumps(params)) == params
    assert params["alpha"] == 0.9 and params["seed"] == 3


def test_unreachable_goal_and_episode_cap(small_problem):
    marked = np.zeros(small_problem.grid.shape, bool)
    marked[small_problem.grid.n // 2, :] = True                # a wall across the grid
    with pytest.raises(LearningError) as info:
        QLearner().learn(small_problem.with_marked(marked))
    assert "\n" not in str(info.value)
    with pytest.raises(LearningError, match="no successful episode in 1 episodes"):
        QLearner(max_episodes=1, init="zero").learn(small_problem)
    full = QLearner().learn(small_problem)
    cap = full.first_success_episode + 1                        # a success, but not yet converged
    assert cap < full.episodes
    capped = QLearner(max_episodes=cap).learn(small_problem)
    assert capped.status == "episode-cap" and capped.cap_hit and capped.episodes == cap
    assert capped.T >= full.T


def test_keeps_the_learner_contract():
    testing = pytest.importorskip("topto.testing")
    testing.check_learner(QLearner, tolerance=0.01)


def test_plan_runs_through_the_entry_point(monkeypatch, tmp_path):
    from topto import plugins
    from topto.app.cli import app

    monkeypatch.delenv(plugins.DISABLE_AUTOLOAD_ENV, raising=False)
    monkeypatch.setattr(plugins.registry, "_REGISTRY", None)
    try:
        assert plugins.get_registry().entry("learner", "q-learning").plugin == "q-learning"
        result = CliRunner().invoke(app, ["plan", "--learner", "q-learning", "--path", "line",
                                          "--grid", "120x100", "--plant", "pinocchio", "--mismatch", "none",
                                          "--max-interactions", "1", "--learner-opt", "alpha=1",
                                          "--out", str(tmp_path / "q"), "--json"])
        assert result.exit_code == 0, result.output
        summary = json.loads(result.stdout)
        assert summary["learner"] == "q-learning" and summary["step1"]["status"] == "converged"
        assert summary["learner_params"]["alpha"] == 1.0 and summary["step1"]["T"] > 0
        bad = CliRunner().invoke(app, ["plan", "--learner", "q-learning", "--learner-opt", "alpha=2",
                                       "--out", str(tmp_path / "bad")])
        assert bad.exit_code == 2 and "alpha must be a number in (0, 1]" in bad.output
    finally:
        monkeypatch.setattr(plugins.registry, "_REGISTRY", None)


def test_the_kernels_build_on_toptos_episode_api():
    """No copy of topto's bookkeeping: the record layout, its helpers and njit are topto's."""
    import inspect

    from topto.learners import episodes
    from topto_qlearning import _kernels as K

    assert K.C_STATUS == episodes.C_STATUS and K.STATUS_STALLED == episodes.STATUS_STALLED
    assert K.record_success is episodes.record_success and K.episode_gate is episodes.episode_gate
    source = inspect.getsource(K)
    assert "from topto.core.jit import njit" in source and "from numba import" not in source
    assert "C_SIZE =" not in source and "def drive" not in source
