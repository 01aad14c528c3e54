"""Learners against the grid optimum, determinism, continuing from a saved state."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from topto.core.errors import LearningError
from topto.core.problem import build_problem
from topto.learners.dp import DPLearner
from topto.learners.sarsa import SarsaLearner
from topto.learners.topto_sarsa import ToptoSarsaLearner


def _brute_force(problem):
    """Minimum T over every admissible index sequence (tiny grids only)."""
    g, lo, hi, feas = problem.grid, problem.actions.lo, problem.actions.hi, problem.feasible
    best = np.inf
    for middle in itertools.product(range(1, g.m), repeat=g.n - 2):
        seq = (0, *middle, 0)
        ok = all(lo[i, seq[i]] <= seq[i + 1] <= hi[i, seq[i]] and feas[i + 1, seq[i + 1]]
                 for i in range(g.n - 1))
        if ok:
            t = sum(2 * g.ds / (g.sd[a] + g.sd[b]) for a, b in zip(seq, seq[1:], strict=False))
            best = min(best, t)
    return best


def test_dp_is_the_grid_optimum(small_constraints):
    problem = build_problem(small_constraints, 6, 7)
    result = DPLearner().learn(problem)
    assert np.isfinite(result.T)
    assert result.T == pytest.approx(_brute_force(problem), rel=1e-12)
    assert result.path[0] == 0 and result.path[-1] == 0


@pytest.mark.parametrize("case, gap", [("line", 1.025), ("cosine", 1.03)])
def test_topto_sarsa_reaches_the_paper_gap(case, gap, request):
    problem = request.getfixturevalue(f"{case}_problem")
    dp = DPLearner().learn(problem)
    ts = ToptoSarsaLearner(seed=0).learn(problem)
    assert ts.status == "converged"
    # DESIGN.md §1: the faithful algorithm converges about 2% above the grid optimum
    # (the bar: 2.5% on the line; the cosine, with more columns, ends 2.3–2.5% above).
    assert dp.T <= ts.T <= gap * dp.T
    assert 0 < ts.first_success_episode <= ts.episodes
    assert ts.history.shape[1] == 2 and ts.history[0, 0] == ts.first_success_episode


def test_sarsa_finds_a_slower_path(line_problem):
    dp = DPLearner().learn(line_problem)
    sa = SarsaLearner(seed=0).learn(line_problem)
    assert sa.T >= dp.T
    assert sa.path[0] == 0 and sa.path[-1] == 0


def test_seeded_runs_are_bit_for_bit_repeatable(small_problem):
    a = ToptoSarsaLearner(seed=7).learn(small_problem)
    b = ToptoSarsaLearner(seed=7).learn(small_problem)
    assert a.T == b.T and a.episodes == b.episodes
    assert np.array_equal(a.path, b.path) and np.array_equal(a.history, b.history)
    assert np.array_equal(a.state.blk, b.state.blk)
    c = ToptoSarsaLearner(seed=8).learn(small_problem)
    assert not np.array_equal(a.state.blk, c.state.blk)


@pytest.mark.parametrize("learner_cls", [ToptoSarsaLearner, SarsaLearner])
def test_relearning_from_saved_state_avoids_marked_states(small_problem, learner_cls):
    learner = learner_cls(seed=1)
    first = learner.learn(small_problem)
    before = first.state.blk.copy()
    marked = np.zeros(small_problem.grid.shape, bool)
    cols = np.arange(20, 30)
    marked[cols, first.path[cols]] = True
    problem2 = small_problem.with_marked(marked)
    again = learner.learn(problem2, state=first.state)
    assert not np.any(marked[np.arange(problem2.grid.n), again.path])
    assert again.T >= DPLearner().learn(problem2).T - 1e-12
    # Relearning started from the first call's Q, and did not modify it in place.
    assert np.array_equal(first.state.blk, before)
    assert not np.array_equal(again.state.blk, before)


def test_episode_cap_is_reported(line_problem):
    with pytest.raises(LearningError, match="no successful episode in 50 episodes"):
        ToptoSarsaLearner(seed=0, max_episodes=50).learn(line_problem)


def test_unreachable_goal_says_where_the_reachable_set_ends(small_problem):
    marked = np.zeros(small_problem.grid.shape, bool)
    marked[30, :] = True
    blocked = small_problem.with_marked(marked)
    with pytest.raises(LearningError, match="reachable set ends at column 29"):
        DPLearner().learn(blocked)


def _stalled(state):
    """A copy of a learner state in which every action from (0, 0) has Q < 0."""
    from topto.learners import qtable as Q

    blk = state.blk.copy()
    o = state.offsets[0, 0]
    width = int(blk[o + Q.B_HI] - blk[o + Q.B_LO]) + 1
    blk[o + Q.B_HEAD:o + Q.B_HEAD + width] = -1.0
    return type(state)(offsets=state.offsets, blk=blk, widths=state.widths, rng=state.rng.copy())


def test_start_stall_guard(small_problem):
    """DESIGN.md §1 pitfall 5: a start state whose actions all have Q < 0 stalls learning."""
    first = ToptoSarsaLearner(seed=0).learn(small_problem)
    with pytest.raises(LearningError, match="stalled"):
        ToptoSarsaLearner(seed=0, stall_guard=False).learn(small_problem, state=_stalled(first.state))
    guarded = ToptoSarsaLearner(seed=0).learn(small_problem, state=_stalled(first.state))
    assert guarded.stall_resets >= 1 and guarded.status == "converged"


def test_bad_parameters_are_refused():
    from topto.core.errors import ConfigError

    with pytest.raises(ConfigError):
        ToptoSarsaLearner(alpha=1.5)
    with pytest.raises(ConfigError):
        ToptoSarsaLearner(max_episodes=0)


_NO_COMPILE_AFTER_WARM_UP = """
import numpy as np
from topto.core.constraints import KinematicConstraints
from topto.core.problem import build_problem
from topto.core.errors import LearningError
from topto.learners import _kernels as K
from topto.learners.dp import DPLearner
from topto.learners.sarsa import SarsaLearner
from topto.learners.topto_sarsa import ToptoSarsaLearner
from topto.learners.topto_sarsa_plus import ToptoSarsaPlusLearner
from topto.paths.spline import SplinePath

K.warm_up()
kernels = {name: f for name, f in vars(K).items() if hasattr(f, "signatures")}
before = {name: len(f.signatures) for name, f in kernels.items()}
s = np.linspace(0.0, 1.0, 41)
q = np.column_stack([0.8 * np.sin(2.5 * s), 0.5 * (s - 0.4) ** 2])
problem = build_problem(KinematicConstraints(SplinePath(s, q, ["a", "b"]), [2.0, 2.0], [10.0, 8.0]), 30, 20)
for learner in (DPLearner(), SarsaLearner(max_episodes=50), ToptoSarsaLearner(max_episodes=50),
                ToptoSarsaPlusLearner()):
    try:
        learner.learn(problem)
    except LearningError:
        pass                                # a capped SARSA: only the kernels' types matter here
print({name: len(f.signatures) - before[name] for name, f in kernels.items() if len(f.signatures) > before[name]})
"""


def test_learning_after_the_warm_up_compiles_nothing():
    """Every kernel a learner calls on a real (read-only) problem was compiled by ``warm_up``:
    otherwise numba compiles inside the reported learning time (0.8 s of it on a fresh install)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _NO_COMPILE_AFTER_WARM_UP], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "{}", done.stdout
