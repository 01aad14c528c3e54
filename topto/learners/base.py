"""The :class:`Learner` interface and what a learner returns."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np

from topto.core.problem import PhaseProblem
from topto.core.trajectory import Trajectory

__all__ = ["Learner", "LearnResult", "Progress", "reachable_column"]

#: ``progress(done, total)``: episodes run so far and the episode cap.
Progress = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class LearnResult:
    """The outcome of one call to :meth:`Learner.learn`.

    Attributes:
        learner: Registry name of the learner.
        path: Velocity index of the trajectory at each column, shape ``(N,)``.
        T: Trajectory time on the grid [s].
        status: ``converged``, ``episode-cap``, ``stalled`` or ``solved`` (dp).
        episodes: Episodes run (0 for dp).
        learn_s: Wall time of learning [s].
        first_success_episode: 1-based episode of the first success (None if none).
        first_success_s: Wall time to the first success [s] (None if none).
        history: ``(K, 2)`` array of (episode, T [s]) of successful episodes.
        stall_resets: Times the start-state stall guard reset Q (0 if never).
        successes: Successful episodes (``history`` keeps the first million).
        state: The learner's own state, passed back to continue learning.
    """

    learner: str
    path: np.ndarray
    T: float
    status: str
    episodes: int = 0
    learn_s: float = 0.0
    first_success_episode: int | None = None
    first_success_s: float | None = None
    history: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    stall_resets: int = 0
    successes: int = 0
    state: Any = None

    @property
    def converged(self) -> bool:
        return self.status in ("converged", "solved")

    @property
    def cap_hit(self) -> bool:
        return self.status == "episode-cap"

    def trajectory(self, problem: PhaseProblem, path) -> Trajectory:
        """The learnt time law on ``path``."""
        return Trajectory(path, problem.grid.s, problem.grid.sd[self.path])


class Learner(abc.ABC):
    """Finds a minimum-time grid path from (0, 0) to (N−1, 0).

    A learner never sees a dynamic model: only the action ranges (kinematics)
    and which states are feasible. Implementations set ``name``.
    """

    #: Registry name.
    name: str = "learner"
    #: The learner takes ``seed`` (topto passes ``--seed``).
    seeded: ClassVar[bool] = False
    #: The learner takes ``max_episodes`` (topto passes ``--episodes``).
    episode_cap: ClassVar[bool] = False

    @abc.abstractmethod
    def learn(self, problem: PhaseProblem, *, state: Any = None,
              progress: Progress | None = None) -> LearnResult:
        """Learn on ``problem``.

        Args:
            problem: The grid problem (its ``feasible`` mask includes marked states).
            state: ``LearnResult.state`` of an earlier call on the same grid, to
                continue from it (the paper's "specialised Q"); None starts afresh.
            progress: Optional callback ``progress(done, total)``.
        """

    def params(self) -> dict:
        """JSON-ready hyper-parameters, written to ``summary.json``."""
        return {}


def reachable_column(problem: PhaseProblem) -> int:
    """The last column some sequence of actions from (0, 0) reaches (−1: the start is infeasible).

    ``N − 1`` means the goal column is reached (not necessarily the goal state); a
    learner can check it before spending episodes on a problem with no trajectory.
    """
    from topto.learners import _kernels as K

    return int(K._forward_reach(problem.actions.lo, problem.actions.hi, problem.feasible))
