"""The public learner-extension API: topto.learners.episodes and topto.learners.qtable.

A tiny learner written here against the API alone (the way docs/plugins.md tells a
plugin author to) must learn the grid optimum; the block layout helpers must agree
with each other; the bookkeeping kernels must follow their documented rules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from topto.core.errors import LearningError
from topto.core.jit import njit
from topto.learners import episodes as E
from topto.learners import qtable
from topto.learners.base import Learner
from topto.learners.dp import DPLearner
from topto.learners.episodes import (
    C_EPISODE,
    EV_NONE,
    Episodes,
    episode_epsilon,
    episode_gate,
    path_time,
    record_success,
)
from topto.learners.qtable import B_FEAS, B_HEAD, B_HI, B_LO
from topto.learners.rng import randint, seed_state, uniform

# ---------------------------------------------------------------------------
# A tiny learner on the API: min-time Q-learning, Q = −(time to go), Q₀ = 0
# (optimistic), greedy, backward replay with α = γ = 1.
# ---------------------------------------------------------------------------


@njit(cache=True)
def _allowed(offsets, blk, feasible, i, jp, n):
    """May the agent move from column i to velocity jp (grid rules of topto's learners)?"""
    if i + 1 == n - 1:
        return jp == 0 and feasible[n - 1, 0]
    return jp > 0 and blk[offsets[i + 1, jp] + B_FEAS] == 1.0


@njit(cache=True)
def _best(offsets, blk, feasible, i, j, n):
    """``(max Q, argmax)`` over the allowed actions of (i, j), highest j' among ties."""
    if i == n - 1:
        return (0.0, 0) if j == 0 else (-np.inf, -1)
    o = offsets[i, j]
    lo, hi = int(blk[o + B_LO]), int(blk[o + B_HI])
    bq, arg = -np.inf, -1
    for jp in range(hi, lo - 1, -1):
        q = blk[o + B_HEAD + hi - jp]
        if q > bq and _allowed(offsets, blk, feasible, i, jp, n):
            bq, arg = q, jp
    return bq, arg


@njit(cache=True)
def _tiny_episodes(offsets, blk, feasible, sd, ds, eps0, rng, ctrl, saved, best, path, hist_ep,
                   hist_t, times, max_episodes, chunk_end):
    n = feasible.shape[0]
    episode = ctrl[C_EPISODE]
    while True:
        event = episode_gate(ctrl, episode, max_episodes, chunk_end)
        if event != EV_NONE:
            break
        episode += 1
        eps = episode_epsilon(ctrl, eps0)
        i, j = 0, 0
        path[0] = 0
        while i < n - 1:
            q, a = _best(offsets, blk, feasible, i, j, n)
            if a < 0:
                break                               # dead end
            if eps > 0.0 and uniform(rng) < eps:
                o = offsets[i, j]
                lo, hi = int(blk[o + B_LO]), int(blk[o + B_HI])
                jp = lo + randint(rng, hi - lo + 1)
                if _allowed(offsets, blk, feasible, i, jp, n) and blk[o + B_HEAD + hi - jp] > -np.inf:
                    a = jp
            i += 1
            j = a
            path[i] = j
        for k in range(i - 1, -1, -1):             # backward replay, last transition first
            o = offsets[k, path[k]]
            qi = o + B_HEAD + int(blk[o + B_HI]) - path[k + 1]
            v, _ = _best(offsets, blk, feasible, k + 1, path[k + 1], n)
            blk[qi] = -2.0 * ds / (sd[path[k]] + sd[path[k + 1]]) + v
        if i == n - 1:
            event = record_success(ctrl, saved, best, path, hist_ep, hist_t, times, episode,
                                   path_time(path, sd, ds), eps > 0.0, 2, eps0 > 0.0)
            if event != EV_NONE:
                break
    ctrl[C_EPISODE] = episode
    return event


@dataclass
class TinyState:
    offsets: np.ndarray
    blk: np.ndarray
    saved: np.ndarray | None = None


class TinyQ(Learner):
    name = "tiny-q"

    def __init__(self, epsilon: float = 0.0, seed: int = 0, max_episodes: int = 200_000):
        self.epsilon, self.seed, self.max_episodes = epsilon, seed, max_episodes

    def params(self) -> dict:
        return {"epsilon": self.epsilon, "seed": self.seed, "max_episodes": self.max_episodes}

    def learn(self, problem, *, state=None, progress=None):
        offsets, blk = qtable.make_blocks(problem.actions.lo, problem.actions.hi)
        qtable.set_feasible(offsets, blk, problem.feasible)
        g = problem.grid
        run = Episodes(g.n, self.max_episodes)
        run.drive(_tiny_episodes, offsets, blk, problem.feasible, g.sd, g.ds, self.epsilon,
                  seed_state(self.seed), progress=progress)
        return run.result(self.name, pick="best", state=TinyState(offsets, blk))


@pytest.mark.parametrize("epsilon", [0.0, 0.1])
def test_a_learner_written_on_the_api_learns_the_grid_optimum(small_problem, epsilon):
    dp = DPLearner().learn(small_problem)
    calls = []
    r = TinyQ(epsilon=epsilon, seed=3).learn(small_problem, progress=lambda d, t: calls.append((d, t)))
    assert r.status == "converged" and r.learner == "tiny-q"
    assert r.T == pytest.approx(dp.T, rel=1e-12)
    assert r.T == pytest.approx(path_time(r.path, small_problem.grid.sd, small_problem.grid.ds), rel=0)
    # The record is what the driver reports.
    assert calls[-1] == (r.episodes, 200_000) and all(a <= b for (a, _), (b, _) in zip(calls, calls[1:], strict=False))
    assert r.successes == len(r.history) and r.history[0, 0] == r.first_success_episode
    assert np.all(np.diff(r.history[:, 0]) > 0) and r.history[:, 1].min() == r.T
    assert r.first_success_s is not None and r.learn_s >= r.first_success_s
    assert np.array_equal(r.state.saved, r.path) and r.state.saved is not r.path
    again = TinyQ(epsilon=epsilon, seed=3).learn(small_problem)
    assert np.array_equal(again.path, r.path) and np.array_equal(again.history, r.history)


def test_the_tiny_learner_keeps_the_learner_contract():
    from topto.testing import check_learner

    check_learner(TinyQ, tolerance=1e-9)


def test_the_cap_is_reported_and_no_success_raises(small_problem):
    capped = TinyQ(max_episodes=3).learn
    with pytest.raises(LearningError, match=r"tiny-q found no successful episode in 3 episodes \(episode-cap\)"):
        capped(small_problem)


# ---------------------------------------------------------------------------
# The block layout
# ---------------------------------------------------------------------------


def test_block_layout_helpers_agree_with_q_values(small_problem):
    lo, hi = small_problem.actions.lo, small_problem.actions.hi
    offsets, blk = qtable.make_blocks(lo, hi)
    width = np.maximum(hi.astype(np.int64) - lo + 1, 0)
    size = B_HEAD + width
    assert offsets.dtype == np.int64 and offsets.shape == lo.shape and blk.size == size.sum()
    # Velocity-major: (i, j) is followed by (i+1, j); the blocks tile the table.
    assert np.array_equal(offsets[1:, :], offsets[:-1, :] + size[:-1, :])
    assert np.array_equal(offsets[0, 1:], offsets[-1, :-1] + size[-1, :-1])
    assert offsets[0, 0] == 0
    assert np.array_equal(blk[offsets + qtable.B_LO], lo) and np.array_equal(blk[offsets + B_HI], hi)
    assert np.array_equal(blk[offsets + qtable.B_TOP], hi) and not blk[offsets + B_FEAS].any()
    qtable.set_feasible(offsets, blk, small_problem.feasible)
    assert np.array_equal(blk[offsets + B_FEAS] == 1.0, small_problem.feasible[:-1])
    rng = np.random.default_rng(0)
    for i, j in zip(rng.integers(0, lo.shape[0], 50), rng.integers(0, lo.shape[1], 50), strict=False):
        values = rng.normal(size=width[i, j])        # Q(lo … hi), increasing j'
        for k, jp in enumerate(range(lo[i, j], hi[i, j] + 1)):
            blk[offsets[i, j] + B_HEAD + hi[i, j] - jp] = values[k]
        assert np.array_equal(qtable.q_values(offsets, blk, i, j), values)
    assert np.array_equal(blk[offsets + B_HI], hi)   # Q writes stayed inside their blocks


def test_ragged_offsets_alone_lay_out_a_table_without_header():
    size = np.array([[2, 0, 3], [1, 4, 0]])
    offsets, total = qtable.ragged_offsets(size)
    assert total == 10 and offsets.tolist() == [[0, 3, 7], [2, 3, 10]]
    assert qtable.ragged_offsets(np.zeros((0, 3), np.int64))[1] == 0


# ---------------------------------------------------------------------------
# The bookkeeping kernels
# ---------------------------------------------------------------------------


def _record(n=4, cap=100, history=E.HISTORY):
    return Episodes(n, cap, history=history)


def _success(run, episode, path, total, explored, patience=2, reexplore=True):
    return record_success(*run.arrays[:2], run.best, np.asarray(path, np.int32), run.hist_ep, run.hist_t,
                          run.times, episode, total, explored, patience, reexplore)


def test_episode_gate_and_epsilon():
    run = _record(cap=10)
    assert episode_gate(run.ctrl, 3, 10, 5) == EV_NONE
    assert episode_gate(run.ctrl, 5, 10, 5) == E.EV_CHUNK and run.ctrl[E.C_STATUS] == E.STATUS_RUNNING
    assert episode_gate(run.ctrl, 10, 10, 10) == E.EV_DONE and run.ctrl[E.C_STATUS] == E.STATUS_CAP
    assert episode_epsilon(run.ctrl, 0.4) == 0.4
    run.ctrl[E.C_GREEDY] = 1
    assert episode_epsilon(run.ctrl, 0.4) == 0.0


def test_record_success_follows_algorithm_3():
    run = _record()
    a, b = [0, 2, 1, 0], [0, 1, 1, 0]
    assert _success(run, 5, a, 2.0, explored=True) == E.EV_FIRST_SUCCESS
    c = run.ctrl
    assert c[E.C_FIRST] == 5 and c[E.C_GREEDY] == 1 and c[E.C_HAVE_SAVED] == 0 and run.best.tolist() == a
    assert _success(run, 6, b, 3.0, explored=False) == EV_NONE        # a new greedy path: saved
    assert run.saved.tolist() == b and run.times.tolist() == [3.0, 2.0] and c[E.C_STREAK] == 1
    assert c[E.C_GREEDY] == 0                                          # … and exploration resumes
    assert _success(run, 9, a, 2.0, explored=True) == EV_NONE and c[E.C_GREEDY] == 1
    assert _success(run, 10, b, 3.0, explored=False) == E.EV_DONE       # the same greedy path again
    assert c[E.C_STATUS] == E.STATUS_CONVERGED and c[E.C_SUCCESSES] == 4
    assert run.history.tolist() == [[5, 2.0], [6, 3.0], [9, 2.0], [10, 3.0]]
    r = run.result("x", pick="saved")
    assert r.path.tolist() == b and r.T == 3.0 and r.status == "converged" and r.first_success_episode == 5
    assert run.result("x", pick="best").path.tolist() == a


def test_patience_without_reexploring_and_a_short_history():
    run = _record(history=2)
    for episode in (1, 2):
        assert _success(run, episode, [0, 1, 1, 0], 1.0, explored=False, patience=3, reexplore=False) != E.EV_DONE
    assert run.ctrl[E.C_GREEDY] == 0 and run.ctrl[E.C_STREAK] == 2
    assert _success(run, 3, [0, 1, 1, 0], 1.0, explored=False, patience=3, reexplore=False) == E.EV_DONE
    assert run.ctrl[E.C_SUCCESSES] == 3 and len(run.history) == 2           # successes count them all


def test_result_without_a_success_and_with_fields():
    run = _record()
    run.ctrl[E.C_STATUS] = E.STATUS_STALLED
    with pytest.raises(LearningError, match=r"found no successful episode in 0 episodes \(dead start\)"):
        run.result("x", reasons={"stalled": "dead start"})
    with pytest.raises(ValueError):
        run.result("x", pick="worst")
    _success(run, 1, [0, 1, 0, 0], 1.5, explored=True)
    r = run.result("x", stall_resets=7)
    assert r.path.tolist() == [0, 1, 0, 0] and r.T == 1.5 and r.stall_resets == 7 and r.status == "stalled"


def test_the_api_names_are_public_and_documented():
    for module in (E, qtable):
        for name in module.__all__:
            assert hasattr(module, name), name
        assert module.__doc__ and "public" in module.__doc__.splitlines()[0].lower()
    for fn in (episode_gate, episode_epsilon, path_time, record_success, Episodes.drive, Episodes.result,
               qtable.make_blocks, qtable.set_feasible, qtable.q_values, qtable.ragged_offsets):
        assert fn.__doc__, fn
    # topto's own learners use the API, not copies of it.
    from topto.learners import _kernels as K

    assert K.record_success is record_success and K.make_blocks is qtable.make_blocks
