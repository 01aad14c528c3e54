"""``dp``: the exact grid optimum by a backward pass (dynamic programming).

The action ranges come from kinematics alone, so the minimum-time grid path is
computable exactly, with no dynamic model either (DESIGN.md §1). It is the
reference every learner is tested against, and a learner in its own right.
"""

from __future__ import annotations

import time

import numpy as np

from topto.core.errors import LearningError
from topto.core.problem import PhaseProblem
from topto.learners import _kernels
from topto.learners.base import Learner, LearnResult

__all__ = ["DPLearner", "unreachable_message", "reachable_column"]


def unreachable_message(problem: PhaseProblem, reach: int) -> str:
    """Say where the reachable set ends when no path reaches (N−1, 0)."""
    n = problem.grid.n
    if reach < 0:
        return "no trajectory: the start state (0, 0) is infeasible"
    if reach == 0:
        g = problem.grid
        lo, hi = max(int(problem.actions.lo[0, 0]), 1), int(problem.actions.hi[0, 0])
        if lo <= hi:
            marked = int(problem.marked[1, lo:hi + 1].sum())
            why = f"{marked} of them marked from measurements" if marked else "above the MVC"
            return (f"no trajectory: every state the start (0, 0) can move to (column 1, ṡ rows {lo}–{hi}) "
                    f"is infeasible ({why})")
        return (f"no trajectory: no action leaves the start state (0, 0) — the smallest velocity "
                f"step ṡ = {g.sd[1]:.4g} 1/s within Δs = {g.ds:.3g} is too steep for the limits; "
                f"use more ṡ rows (M) or fewer columns (N) in --grid")
    return (f"no trajectory reaches (s=1, ṡ=0): the reachable set ends at column "
            f"{reach} of {n - 1} (s = {problem.grid.s[reach]:.4f}); relax the limits or refine the grid")


class DPLearner(Learner):
    """Exact minimum-time path on the grid (stateless: ``state`` is ignored)."""

    name = "dp"

    def learn(self, problem, *, state=None, progress=None) -> LearnResult:
        t0 = time.perf_counter()
        g = problem.grid
        total, path, reach = _kernels.dp_solve(problem.actions.lo, problem.actions.hi,
                                               problem.feasible, g.sd, g.ds)
        elapsed = time.perf_counter() - t0
        if not np.isfinite(total):
            raise LearningError(unreachable_message(problem, int(reach)))
        if progress is not None:
            progress(1, 1)
        return LearnResult(learner=self.name, path=path, T=float(total), status="solved",
                           learn_s=elapsed, first_success_episode=1,
                           first_success_s=elapsed, history=np.array([[1, total]]), successes=1)


def reachable_column(problem: PhaseProblem) -> int:
    """The last column some sequence of actions from (0, 0) reaches (−1: the start is infeasible).

    ``N − 1`` means the goal column is reached (not necessarily the goal state); a
    learner can check it before spending episodes on a problem with no trajectory.
    """
    return int(_kernels._forward_reach(problem.actions.lo, problem.actions.hi, problem.feasible))
