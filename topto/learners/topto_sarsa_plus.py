"""``topto-sarsa-plus``: TOPTO-SARSA with its penalty made exact (DESIGN.md §1, pitfalls 2, 5–7).

TOPTO-SARSA's policy never looks at the size of Q: it takes the highest
pseudo-velocity among the actions whose Q is not negative (paper eq. 6), and
what learning decides is which actions get a negative Q. The paper's penalty
(eq. 7) adds ``ρ^(k−i) R`` to every step of a failed episode, so it also forbids
actions that could still reach the goal; it converges about 2% above the grid
optimum, and on some paths forbids every action of the start state (the stall).

Here an action gets a negative Q exactly when its next state is a proven dead
end — a state all of whose actions are forbidden — and a failed episode is
replayed from the last state whose actions changed, since the steps before it
would be repeated exactly. Exploration is then not needed: where the highest
next velocity an action can reach grows with the current velocity, the path of
highest non-forbidden actions lies above every other path that reaches the
goal, column by column, so it is the grid optimum. Each action is forbidden at
most once, so learning costs at most one pass over the action table: about
0.3 ms on the 350×500 line, against 1–2 s for TOPTO-SARSA.

Measured against ``dp``: equal on the paper's line and cosine and the iiwa
example; within 0.2% on random fine grids (≥ 150 columns, tested). On coarse
grids a large Δs lets a lower velocity reach higher next velocities, and the
greedy path can be slower: over random limits, up to 0.03% at 60 columns, 3% at
20 and far more at 7 (use ``dp`` there).

Relearning after marking (``learn(problem, state=previous)``) keeps the
forbidden actions and dead ends: marked states only remove options, so it goes
on from them (well under a millisecond). The learner is deterministic.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from topto.core.errors import ConfigError, LearningError
from topto.core.problem import PhaseProblem
from topto.learners import _kernels as K
from topto.learners.base import Learner, LearnResult
from topto.learners.dp import unreachable_message

__all__ = ["ToptoSarsaPlusLearner", "PlusState"]


@dataclass
class PlusState:
    """What the learner carries from one call to the next.

    Attributes:
        top: Highest action of each state not yet forbidden, shape ``(N−1, M)``
            (below ``lo``: none left).
        dead: Proven dead ends, shape ``(N, M)``.
        feasible: The feasible states these were learnt on, shape ``(N, M)``.
    """

    top: np.ndarray
    dead: np.ndarray
    feasible: np.ndarray


class ToptoSarsaPlusLearner(Learner):
    """TOPTO-SARSA with exact dead-end backups and replay; no hyper-parameters."""

    name = "topto-sarsa-plus"

    def learn(self, problem: PhaseProblem, *, state=None, progress=None) -> LearnResult:
        t0 = time.perf_counter()
        lo, hi = problem.actions.lo, problem.actions.hi
        if state is not None and not isinstance(state, PlusState):
            raise ConfigError(f"{self.name}: saved state belongs to another learner")
        if state is not None and state.top.shape != lo.shape:
            raise ConfigError(f"{self.name}: saved state belongs to another grid")
        if state is None or np.any(problem.feasible & ~state.feasible):
            # A first call, or states feasible again: what was forbidden may be allowed now.
            state = PlusState(top=hi.copy(), dead=np.zeros(problem.feasible.shape, bool),
                              feasible=problem.feasible.copy())
        else:
            # Clamped to this problem's ranges: a state saved on a grid of the same shape but
            # other limits must never allow an action outside them.
            state = PlusState(top=np.minimum(state.top, hi), dead=state.dead.copy(),
                              feasible=problem.feasible.copy())
        path = np.zeros(problem.grid.n, np.int32)
        found, reach, failures = K.greedy_viable(lo, hi, problem.feasible, state.top, state.dead, path)
        elapsed = time.perf_counter() - t0
        if not found:
            raise LearningError(unreachable_message(problem, int(reach)))
        g = problem.grid
        v = g.sd[path]
        total = float(np.sum(2.0 * g.ds / (v[:-1] + v[1:])))
        episodes = int(failures) + 1
        if progress is not None:
            progress(episodes, episodes)
        return LearnResult(learner=self.name, path=path, T=total, status="converged", episodes=episodes,
                           learn_s=elapsed, first_success_episode=episodes, first_success_s=elapsed,
                           history=np.array([[episodes, total]]), successes=1, state=state)

    # -- state codec (run-directory checkpoints; see Learner.encode_state) ----------------
    state_type = PlusState

    def decode_state(self, arrays) -> PlusState:
        """A :class:`PlusState` from a checkpoint, its shapes checked (the kernel indexes with them)."""
        from topto.learners.base import expect_array

        state = super().decode_state(arrays)
        top = expect_array(state.top, "top", np.int32, (None, None), self.name)
        grid = (top.shape[0] + 1, top.shape[1])
        expect_array(state.dead, "dead", np.bool_, grid, self.name)
        expect_array(state.feasible, "feasible", np.bool_, grid, self.name)
        return state
