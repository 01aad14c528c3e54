"""``greedy``: fastest next velocity that can still reach the goal (bang-bang on the grid).

A backward pass computes the controllable set — the states from which (N−1, 0)
can be reached — and a forward pass takes, at every column, the highest next
velocity inside it. This is the grid version of the classic bang-bang
integration: fast, no learning, usually within a fraction of a percent of ``dp``
(it ignores that a slightly lower velocity now can allow a faster one later).
"""

from __future__ import annotations

import time

import numpy as np

from topto.core.errors import LearningError
from topto.learners.base import Learner, LearnResult


class GreedyLearner(Learner):
    """Highest admissible next velocity within the controllable set."""

    name = "greedy"

    def learn(self, problem, *, state=None, progress=None) -> LearnResult:
        t0 = time.perf_counter()
        g, lo, hi, feas = problem.grid, problem.actions.lo, problem.actions.hi, problem.feasible
        n, m = g.shape
        ok = np.zeros((n, m), bool)              # controllable set
        ok[n - 1, 0] = feas[n - 1, 0]
        for i in range(n - 2, -1, -1):
            start = np.maximum(lo[i], 0 if i + 1 == n - 1 else 1)
            stop = np.minimum(hi[i], m - 1)
            csum = np.concatenate([[0], np.cumsum(ok[i + 1])])
            reach = (stop >= start) & (csum[np.maximum(stop + 1, 0)] - csum[np.clip(start, 0, m)] > 0)
            ok[i] = reach & feas[i]
        if not ok[0, 0]:
            # Say where the reachable set ends, as topto's own learners do.
            from topto.learners.dp import reachable_column, unreachable_message

            raise LearningError(f"greedy: {unreachable_message(problem, reachable_column(problem))}")
        path = np.zeros(n, np.int32)
        j = 0
        for i in range(n - 1):
            start = max(lo[i, j], 0 if i + 1 == n - 1 else 1)
            cand = np.flatnonzero(ok[i + 1, start:hi[i, j] + 1])
            path[i + 1] = j = start + cand[-1]
        sd = g.sd[path]
        total = float(np.sum(2 * g.ds / (sd[1:] + sd[:-1])))
        elapsed = time.perf_counter() - t0
        return LearnResult(self.name, path, total, "solved", learn_s=elapsed,
                           first_success_episode=1, first_success_s=elapsed)
