"""``sarsa``: classical SARSA on the phase-plane grid (paper Algorithm 2).

Shared with ``topto-sarsa`` (Algorithm 3), which differs in its exploitation
rule and its penalty back-propagation. Choices where the paper is ambiguous are
documented where they are made, in ``_kernels.py`` (DESIGN.md §1); the Q table's
layout is :mod:`topto.learners.qtable`'s, the episode bookkeeping and the chunked
driver are :mod:`topto.learners.episodes`' (shared with plugin learners):

- next velocities are rounded inward to the grid (``ceil(lo) … floor(hi)``);
  states left with no action are dead ends;
- velocity 0 is an action only into the last column (no "never move" success);
- actions with Q < 0 are never taken, in exploration and exploitation; Q starts at 0;
- a dead end ends the episode with the penalty of the move into it;
- convergence: after a success ε is set to 0; two identical greedy successes in a
  row (Alg. 3 lines 23–30) end learning; the episode cap is reported, never silent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topto.core.checks import check_number
from topto.core.errors import ConfigError, LearningError
from topto.core.problem import PhaseProblem
from topto.learners import _kernels as K
from topto.learners import qtable
from topto.learners.base import Learner, LearnResult
from topto.learners.dp import reachable_column, unreachable_message
from topto.learners.episodes import Episodes

__all__ = ["SarsaLearner", "SarsaState"]

#: Default episode cap: the paper's 100 000 is tight (DESIGN.md §1 pitfall 6).
DEFAULT_MAX_EPISODES = 200_000


@dataclass
class SarsaState:
    """What SARSA carries from one learning call to the next (specialised Q).

    Attributes:
        offsets: Start of each state's block in ``blk``, shape ``(N−1, M)``.
        blk: Q table and per-state data (layout in :mod:`topto.learners.qtable`).
        widths: Number of actions of each state (checks the grid is the same).
        rng: xorshift64* generator state (continues the random stream).
        saved: Last saved greedy policy (velocity index per column) or None.
    """

    offsets: np.ndarray
    blk: np.ndarray
    widths: np.ndarray
    rng: np.ndarray
    saved: np.ndarray | None = None

    def q(self, i: int, j: int) -> np.ndarray:
        """Q of the actions ``lo … hi`` of state (i, j), in increasing next velocity."""
        return K.q_values(self.offsets, self.blk, i, j)


def _widths(problem: PhaseProblem) -> np.ndarray:
    """Number of in-range actions of each state, shape ``(N−1, M)``."""
    return np.maximum(problem.actions.hi.astype(np.int64) - problem.actions.lo + 1, 0)


def _real(learner, name, value, lo, hi, low_open=False, high_open=False) -> float:
    """A float parameter in [lo, hi] (open ends as asked), or a one-line ConfigError."""
    return check_number(value, name, lo, hi, lo_open=low_open, hi_open=high_open, where=f"{learner} ")


def _integer(learner, name, value, lo, hi) -> int:
    return check_number(value, name, lo, hi, integer=True, where=f"{learner} ")


class SarsaLearner(Learner):
    """Tabular SARSA with ε-greedy exploration on the grid.

    Args:
        alpha: Learning coefficient α, 0 < α ≤ 1 (paper: 0.8).
        gamma: Discount factor γ, 0 ≤ γ < 1 (paper: 0.8).
        epsilon: Exploration probability ε, 0 ≤ ε ≤ 1 (paper: 0.4).
        max_episodes: Episode cap (reported when hit).
        seed: Seed of the random stream, 0 ≤ seed < 2⁶³; equal seeds give equal results.
        stall_guard: Reset the start state's Q to 0 when every action from it has
            become negative, instead of stopping as ``stalled``.
    """

    name = "sarsa"
    _mode = K.MODE_SARSA
    _backprop = False

    seeded = True
    episode_cap = True

    def __init__(self, alpha: float = 0.8, gamma: float = 0.8, epsilon: float = 0.4,
                 max_episodes: int = DEFAULT_MAX_EPISODES, seed: int = 0,
                 stall_guard: bool = True, rho: float = 0.8):
        self.alpha = _real(self.name, "alpha", alpha, 0.0, 1.0, low_open=True)
        self.gamma = _real(self.name, "gamma", gamma, 0.0, 1.0, high_open=True)
        self.epsilon = _real(self.name, "epsilon", epsilon, 0.0, 1.0)
        self.rho = _real(self.name, "rho", rho, 0.0, 1.0, high_open=True)
        self.max_episodes = _integer(self.name, "max_episodes", max_episodes, 1, 2 ** 62)
        self.seed = _integer(self.name, "seed", seed, 0, 2 ** 63 - 1)
        if not isinstance(stall_guard, bool):
            raise ConfigError(f"{self.name} stall_guard must be true or false, got {stall_guard!r}")
        self.stall_guard = stall_guard

    def params(self) -> dict:
        p = {"alpha": self.alpha, "gamma": self.gamma, "epsilon": self.epsilon,
             "max_episodes": self.max_episodes, "seed": self.seed,
             "stall_guard": self.stall_guard}
        if self._backprop:
            p["rho"] = self.rho
        return p

    def _fresh_state(self, problem: PhaseProblem) -> SarsaState:
        offsets, blk = qtable.make_blocks(problem.actions.lo, problem.actions.hi)
        return SarsaState(offsets=offsets, blk=blk, widths=_widths(problem), rng=K.seed_state(self.seed))

    def learn(self, problem, *, state=None, progress=None) -> LearnResult:
        if state is None:
            state = self._fresh_state(problem)
        else:
            if not isinstance(state, SarsaState) or not np.array_equal(state.widths, _widths(problem)):
                raise ConfigError(f"{self.name}: saved state belongs to another grid or learner")
            state = SarsaState(offsets=state.offsets, blk=state.blk.copy(), widths=state.widths,
                               rng=state.rng.copy(), saved=None)
        qtable.set_feasible(state.offsets, state.blk, problem.feasible)
        g = problem.grid
        n = g.n
        # An unreachable goal would burn the whole episode cap: say so at once.
        reach = reachable_column(problem)
        if reach < n - 1:
            raise LearningError(unreachable_message(problem, reach))
        run = Episodes(n, self.max_episodes)
        params = np.array([self.alpha, self.gamma, self.rho, self.epsilon])
        run.drive(K.run_episodes, state.offsets, state.blk, problem.feasible, g.sd, g.ds, params,
                  self._mode, self._backprop, self.stall_guard, state.rng, np.zeros(n, np.int64),
                  progress=progress)
        # The last saved greedy policy, else (only exploring successes) the fastest one.
        return run.result(
            self.name, pick="saved",
            state=state)

    # -- state codec (run-directory checkpoints; see Learner.encode_state) ----------------
    state_type = SarsaState

    def decode_state(self, arrays) -> SarsaState:
        """A :class:`SarsaState` from a checkpoint, checked so that the kernels stay in bounds."""
        state = super().decode_state(arrays)
        _check_state(state, self.name)
        return state


def _check_state(state: SarsaState, name: str) -> None:
    """ValueError unless ``state``'s blocks are laid out as ``_kernels.make_blocks`` lays them
    out: the kernels index ``blk`` with its headers, unchecked."""
    from topto.learners.base import expect_array

    widths = expect_array(state.widths, "widths", np.int64, (None, None), name)
    expect_array(state.offsets, "offsets", np.int64, widths.shape, name)
    blk = expect_array(state.blk, "blk", np.float64, (None,), name)
    expect_array(state.rng, "rng", np.uint64, (1,), name)
    if state.saved is not None:
        expect_array(state.saved, "saved", np.int32, (widths.shape[0] + 1,), name)
    if widths.size == 0 or widths.min() < 0:
        raise ValueError(f"{name} state: negative or no action counts")
    order = (K.B_HEAD + widths).T.ravel()
    ends = np.cumsum(order)
    if blk.size != ends[-1] or not np.array_equal(state.offsets, (ends - order).reshape(widths.shape[::-1]).T):
        raise ValueError(f"{name} state: the Q table's layout does not match its action counts")
    lo, hi, top = (blk[state.offsets + h] for h in (K.B_LO, K.B_HI, K.B_TOP))
    m = widths.shape[1]
    with np.errstate(invalid="ignore"):
        whole = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(top) & (lo == np.round(lo)) & (hi == np.round(hi)) \
            & (top == np.round(top)) & (np.abs(lo) < 2 ** 31) & (np.abs(hi) < 2 ** 31) & (np.abs(top) < 2 ** 31)
    if not whole.all():
        raise ValueError(f"{name} state: a Q table header is not an integer")
    some = widths > 0
    if not (np.array_equal(np.maximum(hi - lo + 1, 0), widths) and np.all(top <= hi)
            and np.all(lo[some] >= 0) and np.all(hi[some] <= m - 1)):
        raise ValueError(f"{name} state: a Q table header is outside the grid's action ranges")
