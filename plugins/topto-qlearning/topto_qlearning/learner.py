"""``q-learning``: tabular Q-learning on the phase-plane grid, the off-policy sibling of SARSA.

The agent walks the grid from (0, 0) to (N−1, 0) like topto's ``sarsa``: a state is
(i, j), an action the next velocity index j' within ``problem.actions.lo … hi``, and
the TD target of an update is ``−Δt + γ max_a Q(S', a)`` (Q-learning) instead of the
next action actually taken (SARSA). Choices, where topto's learners have conventions
(README "Where the paper is ambiguous") and where Q-learning needs its own:

- **reward −Δt** of the segment, Δt = 2Δs / (ṡⱼ + ṡⱼ′), and γ = 1 by default: the
  return is then minus the trajectory time and the fixed point of the update is
  the grid optimum (dp's). The paper's reward ṡₖ + ṡₖ₊₁ (eq. 5) is not a time and,
  maximised by a max-based target, does not give the fastest path.
- **grid rules as in sarsa**: next velocities lo … hi (rounded inward by topto);
  velocity index 0 is an action only into the last column; moves into states the
  problem marks infeasible (above the MVC, the last column but (N−1, 0), states
  marked by measurements) are not actions.
- **dead ends**: a state with no action left ends the episode, and the move into it
  gets the penalty −∞ at once (a certain failure on the deterministic grid, not
  averaged by α). An action with Q = −∞ is never taken again, in exploration and
  exploitation, and ``max`` ignores it — sarsa's "never take Q < 0" rule for a
  reward that is always negative. Through the max, a state whose every action is
  dead becomes a dead end itself in the same backward replay.
- **optimistic initialisation** (``init="optimistic"``, default): Q starts at
  −Δt(j, j') − h(i+1, j'), h a lower bound on the time to go from the action
  ranges' upper ends and a braking envelope with one deceleration per column
  (``_kernels.heuristic``; at the start 3.9% (line) and 5.7% (cosine) below the
  optimum of the paper's grids, with 7 400 / 11 200 dead-end states left to
  find). Every Q starts at or above its true value, so the greedy policy
  explores by optimism and ε = 0 is the default. ``init="zero"`` (Q = 0) is the
  textbook optimistic start, much slower on large grids.
- **backward replay** (Lin 1992): each episode's transitions are updated last first,
  so the outcome reaches the start state in one episode. With α = 1 (the default:
  the grid is deterministic) an update sets Q(S, A) to −Δt + max Q(S').
- **stopping**: after a success the next episodes are greedy (ε = 0); ``patience``
  (2) greedy successes in a row along the same path stop learning (``converged``).
  With γ = 1 and the optimistic start, −V(0, 0) never exceeds the grid optimum, so
  a greedy path that repeats is the grid optimum (up to float32 rounding of Q,
  ~1e-6 of T); ``tolerance`` > 0 also stops once the best trajectory is within that
  fraction of −V(0, 0) (a certified gap). The episode cap is reported
  (``episode-cap``); no successful episode at all raises LearningError.
- **result**: the fastest successful episode (on convergence, the repeated greedy
  path); ``history`` holds (episode, T) of every successful episode.
- **continuation** (step 2): ``learn(problem, state=previous)`` keeps Q, kills the
  moves into the states newly infeasible and continues; the values learnt elsewhere
  stay optimistic for the smaller problem, so the stopping rules still hold. A
  state from another grid raises ConfigError; a problem with states feasible again
  that the saved state had as infeasible starts afresh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from topto.core.checks import check_number
from topto.core.errors import ConfigError, LearningError
from topto.learners.base import Learner, LearnResult
from topto.learners.dp import reachable_column
from topto.learners.episodes import Episodes

from . import _kernels as K

__all__ = ["DEFAULT_MAX_EPISODES", "QLearner", "QState"]

#: Default episode cap. An episode costs 10–20 µs on the paper's grids, and proving
#: the optimum on the cosine grid takes ~260 000 (topto's sarsa default, 200 000,
#: would stop it short).
DEFAULT_MAX_EPISODES = 1_000_000

_INITS = {"optimistic": K.INIT_OPTIMISTIC, "zero": K.INIT_ZERO}
_WARM = False


def _warm() -> None:
    global _WARM
    if not _WARM:
        K.warm_up()
        _WARM = True


@dataclass
class QState:
    """What Q-learning carries from one ``learn`` call to the next.

    Attributes:
        shape: Grid shape ``(N, M)``.
        lo, hi: The action table it was built for (checks the grid is the same).
        init: Initialisation used (``optimistic`` or ``zero``).
        qlo, qhi, off, q: The stored action ranges, offsets and the Q table (float32).
        v, arg: max Q and the greedy action of every state.
        feasible: The feasible mask Q reflects.
        rng: xorshift64* generator state (continues the random stream).
        saved: Path of the last result, or None.
    """

    shape: tuple
    lo: np.ndarray
    hi: np.ndarray
    init: str
    qlo: np.ndarray
    qhi: np.ndarray
    off: np.ndarray
    q: np.ndarray
    v: np.ndarray
    arg: np.ndarray
    feasible: np.ndarray
    rng: np.ndarray
    saved: np.ndarray | None = None

    def copy(self) -> QState:
        return QState(self.shape, self.lo, self.hi, self.init, self.qlo, self.qhi, self.off,
                      self.q.copy(), self.v.copy(), self.arg.copy(), self.feasible.copy(),
                      self.rng.copy(), None if self.saved is None else self.saved.copy())

    def q_values(self, i: int, j: int) -> np.ndarray:
        """Q of the actions ``lo … hi`` of state (i, j), in increasing next velocity
        (−∞ for the actions that are dead or were never stored)."""
        lo, hi = int(self.lo[i, j]), int(self.hi[i, j])
        out = np.full(max(hi - lo + 1, 0), -np.inf)
        a, b = int(self.qlo[i, j]), int(self.qhi[i, j])
        if a <= b:
            o = int(self.off[i, j])
            out[a - lo:b - lo + 1] = self.q[o:o + b - a + 1]
        return out


def _real(name, value, lo, hi, low_open=False, high_open=False) -> float:
    """A float parameter in [lo, hi] (open ends as asked), or a one-line ConfigError."""
    return check_number(value, name, lo, hi, lo_open=low_open, hi_open=high_open, where="q-learning ")


def _integer(name, value, lo, hi) -> int:
    return check_number(value, name, lo, hi, integer=True, where="q-learning ")


class QLearner(Learner):
    """Tabular Q-learning with backward replay and an optimistic start.

    Args:
        alpha: Learning rate α, 0 < α ≤ 1 (default 1: the grid is deterministic).
        gamma: Discount factor γ, 0 < γ ≤ 1 (default 1: the return is −T; the stopping
            guarantees need γ = 1).
        epsilon: Exploration probability ε, 0 ≤ ε ≤ 1 (default 0: optimism explores).
        init: ``optimistic`` (admissible time-to-go bound, default) or ``zero``.
        patience: Greedy successes in a row along the same path that stop learning
            (integer ≥ 2).
        tolerance: If > 0, also stop once the best T is within this fraction of the
            optimistic bound −V(0, 0) (0 ≤ tolerance < 1; needs γ = 1).
        max_episodes: Episode cap (reported when hit).
        seed: Seed of the random stream, 0 ≤ seed < 2⁶³; equal seeds give equal results.
    """

    name = "q-learning"

    seeded = True
    episode_cap = True

    def __init__(self, alpha: float = 1.0, gamma: float = 1.0, epsilon: float = 0.0,
                 init: str = "optimistic", patience: int = 2, tolerance: float = 0.0,
                 max_episodes: int = DEFAULT_MAX_EPISODES, seed: int = 0):
        self.alpha = _real("alpha", alpha, 0.0, 1.0, low_open=True)
        self.gamma = _real("gamma", gamma, 0.0, 1.0, low_open=True)
        self.epsilon = _real("epsilon", epsilon, 0.0, 1.0)
        if init not in _INITS:
            raise ConfigError(f"q-learning init must be one of {', '.join(_INITS)}, got {init!r}")
        self.init = init
        self.patience = _integer("patience", patience, 2, 2 ** 62)
        self.tolerance = _real("tolerance", tolerance, 0.0, 1.0, high_open=True)
        if self.tolerance > 0 and self.gamma != 1.0:
            raise ConfigError(f"q-learning tolerance needs gamma = 1 (the bound is a time), got gamma = {gamma!r}")
        self.max_episodes = _integer("max_episodes", max_episodes, 1, 2 ** 62)
        self.seed = _integer("seed", seed, 0, 2 ** 63 - 1)

    def params(self) -> dict:
        return {"alpha": self.alpha, "gamma": self.gamma, "epsilon": self.epsilon,
                "init": self.init, "patience": self.patience, "tolerance": self.tolerance,
                "max_episodes": self.max_episodes, "seed": self.seed}

    # -- state --------------------------------------------------------------------------
    def _fresh_state(self, problem) -> QState:
        g = problem.grid
        lo, hi, feas = problem.actions.lo, problem.actions.hi, problem.feasible
        n, m = g.shape
        init = _INITS[self.init]
        h = K.heuristic(lo, hi, feas, g.sd, g.ds)
        qlo, qhi = K.stored_ranges(lo, hi, feas, h, init)
        off, size = K.make_offsets(qlo, qhi)
        q = np.empty(size, np.float32)
        K.init_q(qlo, qhi, off, feas, g.sd, g.ds, h, init, q)
        v = np.empty((n, m), np.float32)
        arg = np.empty((n - 1, m), np.int32)
        K.init_values(qlo, qhi, off, feas, q, v, arg)
        return QState(shape=(n, m), lo=lo, hi=hi, init=self.init, qlo=qlo, qhi=qhi, off=off, q=q,
                      v=v, arg=arg, feasible=np.array(feas, bool), rng=K.seed_state(self.seed))

    def _continued_state(self, problem, state) -> QState:
        if not isinstance(state, QState):
            raise ConfigError(f"q-learning: saved state is a {type(state).__name__}, not a q-learning state")
        shape = problem.grid.shape
        if tuple(state.shape) != tuple(shape):
            raise ConfigError(f"q-learning: saved state belongs to a {state.shape[0]}x{state.shape[1]} grid, "
                              f"this problem's is {shape[0]}x{shape[1]}")
        if not (np.array_equal(state.lo, problem.actions.lo) and np.array_equal(state.hi, problem.actions.hi)):
            raise ConfigError("q-learning: saved state belongs to another problem "
                              "(same grid size, different action ranges)")
        if state.init != self.init:
            raise ConfigError(f"q-learning: saved state was learnt with init={state.init}, "
                              f"this learner has init={self.init}")
        feas = np.asarray(problem.feasible, bool)
        if np.any(feas & ~state.feasible):
            # States feasible again: dead ends learnt through them may be wrong; start afresh.
            fresh = self._fresh_state(problem)
            fresh.rng = state.rng.copy()
            return fresh
        state = state.copy()
        newly = state.feasible & ~feas
        if newly.any():
            K.kill_states(state.qlo, state.qhi, state.off, newly, state.q, state.v, state.arg)
            state.feasible = feas.copy()
        return state

    # -- learning -----------------------------------------------------------------------
    def learn(self, problem, *, state=None, progress=None) -> LearnResult:
        _warm()
        t0 = time.perf_counter()
        g = problem.grid
        n = g.n
        feas = problem.feasible
        # An unreachable goal would burn the whole episode cap: say so at once.
        reach = reachable_column(problem)
        if reach < n - 1:
            from topto.learners.dp import unreachable_message

            raise LearningError(f"q-learning: {unreachable_message(problem, reach)}")
        state = self._fresh_state(problem) if state is None else self._continued_state(problem, state)
        run = Episodes(n, self.max_episodes)
        params = np.array([self.alpha, self.gamma, self.epsilon, self.tolerance])
        run.drive(K.run_episodes, state.qlo, state.qhi, state.off, state.q, state.v, state.arg, feas,
                  g.sd, g.ds, params, self.patience, state.rng, progress=progress, t0=t0)
        ctrl = run.ctrl
        if run.succeeded and ctrl[K.C_STATUS] == K.STATUS_STALLED:
            # Cannot happen: dead ends are certain, so a dead start state rules out a success.
            raise LearningError("q-learning: the start state became a dead end after a success (internal error)")
        # The fastest successful episode (on convergence, the repeated greedy path).
        return run.result(
            self.name, pick="best",
            reasons={"stalled": "every action from the start state led to a dead end",
                     "episode-cap": f"episode cap {self.max_episodes} hit"},
            successes=int(ctrl[K.C_SUCCESSES]), state=state)

    # -- state codec (run-directory checkpoints; see topto's Learner.encode_state) ---------
    state_type = QState

    def decode_state(self, arrays) -> QState:
        """A :class:`QState` from a checkpoint, checked so that the kernels stay in bounds
        (they index ``q`` with ``off``, ``qlo``, ``qhi`` and ``arg``, unchecked)."""
        from topto.learners.base import expect_array

        arrays = dict(arrays)
        shape = arrays.get("shape")
        if (not isinstance(shape, list) or len(shape) != 2
                or not all(isinstance(w, int) and not isinstance(w, bool) and w >= 2 for w in shape)):
            raise ValueError(f"q-learning state: shape {shape!r} is not a grid size")
        arrays["shape"] = n, m = tuple(shape)
        state = super().decode_state(arrays)
        if state.init not in _INITS:
            raise ValueError(f"q-learning state: init {state.init!r} is not one of {', '.join(_INITS)}")
        seg = (n - 1, m)
        lo, hi = (expect_array(getattr(state, k), k, np.int32, seg, self.name) for k in ("lo", "hi"))
        qlo, qhi = (expect_array(getattr(state, k), k, np.int32, seg, self.name) for k in ("qlo", "qhi"))
        off = expect_array(state.off, "off", np.int64, seg, self.name)
        q = expect_array(state.q, "q", np.float32, (None,), self.name)
        expect_array(state.v, "v", np.float32, (n, m), self.name)
        arg = expect_array(state.arg, "arg", np.int32, seg, self.name)
        expect_array(state.feasible, "feasible", np.bool_, (n, m), self.name)
        expect_array(state.rng, "rng", np.uint64, (1,), self.name)
        if state.saved is not None:
            expect_array(state.saved, "saved", np.int32, (n,), self.name)
        stored = qlo <= qhi
        want_off, size = K.make_offsets(qlo, qhi)
        if size != q.size or not np.array_equal(off, want_off):
            raise ValueError("q-learning state: the Q table's layout does not match its stored ranges")
        if not (np.all(qlo[stored] >= np.maximum(lo[stored], 0))
                and np.all(qhi[stored] <= np.minimum(hi[stored], m - 1))
                and np.all((arg == -1) | (stored & (arg >= qlo) & (arg <= qhi)))):
            raise ValueError("q-learning state: a stored range or greedy action is outside the action ranges")
        return state
