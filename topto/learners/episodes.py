"""Episode bookkeeping and the chunked episode driver of the phase-plane learners (public API).

An episodic learner (topto's ``sarsa`` and ``topto-sarsa``, the ``q-learning``
plugin) runs its episodes in a numba kernel and shares everything around the
learning rule:

- **the record** — the arrays a kernel counts and records successes into
  (``Episodes.arrays``, in this order; the kernel takes them after its own arrays,
  followed by ``max_episodes, chunk_end``):

  ============  ==================  ===================================================
  ``ctrl``      int64 ``(C_SIZE,)``  counters and status, layout ``C_*`` below
  ``saved``     int32 ``(N,)``       the saved greedy path (velocity index per column)
  ``best``      int32 ``(N,)``       the fastest successful path so far
  ``path``      int32 ``(N,)``       scratch: the kernel writes the current episode here
  ``hist_ep``   int64 ``(H,)``       1-based episode of each success (first ``H`` kept)
  ``hist_t``    float64 ``(H,)``     its trajectory time T [s]
  ``times``     float64 ``(2,)``     (T of ``saved`` [s], T of ``best`` [s]); ``inf`` if none
  ============  ==================  ===================================================

- **kernel helpers** (numba, ``cache=True``), called from the learner's own loop:
  ``episode_gate`` (episode cap and chunk end), ``episode_epsilon`` (ε, 0 while
  exploiting after a success), ``path_time`` (T of a path) and ``record_success``
  (history, best path, first success and the convergence test: Alg. 3 lines 23–30);
- **the driver** (Python): ``Episodes.drive`` calls the kernel chunk by chunk,
  reports progress and times the first success; ``Episodes.result`` builds the
  ``LearnResult``.

Why the loop is the learner's and not a shared kernel taking a per-episode function:
numba does not cache a function that receives another jitted function as an argument
(it is compiled anew in every process), and learners differ in what happens between
episodes (the stall guard, a dead start state, a certified gap). A kernel looks like::

    @njit(cache=True)
    def run_episodes(<own arrays>, eps0, rng, ctrl, saved, best, path, hist_ep, hist_t,
                     times, max_episodes, chunk_end):
        episode = ctrl[C_EPISODE]
        while True:
            event = episode_gate(ctrl, episode, max_episodes, chunk_end)
            if event != EV_NONE:
                break
            episode += 1
            eps = episode_epsilon(ctrl, eps0)
            ...                  # walk from (0, 0), write path[0 … N−1], update Q
            if success:
                event = record_success(ctrl, saved, best, path, hist_ep, hist_t, times, episode,
                                       path_time(path, sd, ds), ctrl[C_GREEDY] == 0, 2, True)
                if event != EV_NONE:
                    break
        ctrl[C_EPISODE] = episode
        return event

Units: T and times in seconds; episodes 1-based; ``sd`` [1/s]; ``ds`` dimensionless.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from topto.core.errors import LearningError
from topto.core.jit import njit
from topto.learners.base import LearnResult, Progress

__all__ = [
    "C_EPISODE", "C_GREEDY", "C_HAVE_SAVED", "C_STATUS", "C_FIRST", "C_SUCCESSES", "C_HIST",
    "C_STALL_RESETS", "C_STEPS", "C_STREAK", "C_SIZE",
    "STATUS_RUNNING", "STATUS_CONVERGED", "STATUS_CAP", "STATUS_STALLED", "STATUS_NAMES",
    "EV_NONE", "EV_CHUNK", "EV_FIRST_SUCCESS", "EV_DONE",
    "CHUNK", "HISTORY",
    "episode_gate", "episode_epsilon", "path_time", "record_success", "Episodes",
]

# Layout of the ``ctrl`` int64 array (in/out state of the episode loop).
C_EPISODE = 0          # episodes run so far
C_GREEDY = 1           # 1 while ε is set to 0 after a success (Alg. 3 line 25)
C_HAVE_SAVED = 2       # 1 once a greedy path has been saved
C_STATUS = 3           # see STATUS_*
C_FIRST = 4            # first successful episode (1-based), −1 before
C_SUCCESSES = 5        # successful episodes so far
C_HIST = 6             # entries used in the history arrays
C_STALL_RESETS = 7     # times a start-state stall guard fired (learner's own; 0 if none)
C_STEPS = 8            # steps (actions taken) so far (learner's own)
C_STREAK = 9           # greedy successes in a row along the saved path
C_SIZE = 10

STATUS_RUNNING = 0
STATUS_CONVERGED = 1   # ``patience`` greedy successes along one path (Alg. 3 line 30)
STATUS_CAP = 2         # the episode cap was hit (reported, never silent)
STATUS_STALLED = 3     # no action is left at the start state (DESIGN.md §1 pitfall 5)

#: ``LearnResult.status`` of each ``STATUS_*`` a learning call ends with.
STATUS_NAMES = {STATUS_CONVERGED: "converged", STATUS_CAP: "episode-cap", STATUS_STALLED: "stalled"}

# Events a kernel returns.
EV_NONE = -1           # (helpers only) nothing happened: run the next episode
EV_CHUNK = 0           # a chunk of episodes ended (``chunk_end``)
EV_FIRST_SUCCESS = 1   # the first success happened (so the caller can time it)
EV_DONE = 2            # learning is over (status in ``ctrl``)

#: Episodes per kernel call between progress updates.
CHUNK = 4096
#: Most successful episodes kept in the history (Fig. 7); ``successes`` counts them all,
#: so a truncated history is visible.
HISTORY = 1_000_000


@njit(cache=True)
def episode_gate(ctrl, episode, max_episodes, chunk_end):
    """Before an episode: ``EV_DONE`` at the cap (status ``STATUS_CAP``), ``EV_CHUNK`` at
    the chunk's end, else ``EV_NONE``. ``episode``: episodes run so far."""
    if episode >= max_episodes:
        ctrl[C_STATUS] = STATUS_CAP
        return EV_DONE
    if episode >= chunk_end:
        return EV_CHUNK
    return EV_NONE


@njit(cache=True)
def episode_epsilon(ctrl, eps0):
    """ε of the next episode: 0 while exploiting after a success (Alg. 3 line 25), else ε₀."""
    return 0.0 if ctrl[C_GREEDY] == 1 else eps0


@njit(cache=True)
def path_time(path, sd, ds):
    """Trajectory time [s] of a grid path: Σ 2Δs / (ṡ_c + ṡ_{c+1}) over its N−1 segments.

    Summed column by column from s = 0 (the order fixes the rounding: seeded runs are
    bit-for-bit repeatable).
    """
    total = 0.0
    for c in range(path.size - 1):
        total += 2.0 * ds / (sd[path[c]] + sd[path[c + 1]])
    return total


@njit(cache=True)
def record_success(ctrl, saved, best, path, hist_ep, hist_t, times, episode, total,
                   explored, patience, reexplore):
    """Record the successful episode ``episode`` (its path in ``path``, time ``total`` [s]).

    Counts it, appends (episode, T) to the history while there is room, keeps the
    fastest path in ``best`` and the first success in ``C_FIRST``. Then the
    convergence test (Alg. 3 lines 23–30, generalised by ``patience``):

    - ``explored`` (the episode ran before exploitation began): exploit next (ε = 0,
      line 25);
    - else the greedy path is compared with ``saved``: the same path adds one to the
      streak; a new one is saved (line 28) and starts a streak of 1, and with
      ``reexplore`` exploration resumes. ``patience`` greedy successes in a row along
      one path end learning (``STATUS_CONVERGED``; line 30 is ``patience = 2``).

    Returns ``EV_DONE`` on convergence, ``EV_FIRST_SUCCESS`` on the first success,
    else ``EV_NONE``.
    """
    ctrl[C_SUCCESSES] += 1
    h = ctrl[C_HIST]
    if h < hist_ep.size:
        hist_ep[h] = episode
        hist_t[h] = total
        ctrl[C_HIST] = h + 1
    if total < times[1]:
        times[1] = total
        best[:] = path
    first = ctrl[C_FIRST] < 0
    if first:
        ctrl[C_FIRST] = episode
    if explored:
        ctrl[C_GREEDY] = 1                          # Alg. 3 line 25: exploit next
    else:
        same = ctrl[C_HAVE_SAVED] == 1
        if same:
            for c in range(path.size):
                if saved[c] != path[c]:
                    same = False
                    break
        if same:
            ctrl[C_STREAK] += 1
        else:
            saved[:] = path                         # line 28: save the greedy path
            times[0] = total
            ctrl[C_HAVE_SAVED] = 1
            ctrl[C_STREAK] = 1
        if ctrl[C_STREAK] >= patience:
            ctrl[C_STATUS] = STATUS_CONVERGED       # line 30
            return EV_DONE
        if not same and reexplore:
            ctrl[C_GREEDY] = 0                      # line 28: explore again
    if first:
        return EV_FIRST_SUCCESS
    return EV_NONE


class Episodes:
    """The record of one learning call, its chunked driver and the result it ends with.

    Args:
        n: Grid columns N (length of the path arrays).
        max_episodes: Episode cap of this call.
        history: Most successes kept in the history (``min(history, max_episodes)``).

    Attributes:
        ctrl, saved, best, path, hist_ep, hist_t, times: The record (module docstring).
        max_episodes: The cap.
        learn_s: Wall time of ``drive`` [s] (from ``t0`` if given).
        first_success_s: Wall time to the first success [s], None before it.
    """

    def __init__(self, n: int, max_episodes: int, *, history: int = HISTORY):
        self.max_episodes = int(max_episodes)
        self.ctrl = np.zeros(C_SIZE, np.int64)
        self.ctrl[C_FIRST] = -1
        self.saved = np.zeros(n, np.int32)
        self.best = np.zeros(n, np.int32)
        self.path = np.zeros(n, np.int32)
        self.hist_ep = np.zeros(min(history, self.max_episodes), np.int64)
        self.hist_t = np.zeros(self.hist_ep.size)
        self.times = np.array([np.inf, np.inf])
        self.learn_s = 0.0
        self.first_success_s: float | None = None

    @property
    def arrays(self) -> tuple:
        """``(ctrl, saved, best, path, hist_ep, hist_t, times)``, the order kernels take them."""
        return self.ctrl, self.saved, self.best, self.path, self.hist_ep, self.hist_t, self.times

    def drive(self, kernel: Callable[..., int], *args: Any, progress: Progress | None = None,
              chunk: int = CHUNK, t0: float | None = None) -> int:
        """Run ``kernel(*args, *self.arrays, max_episodes, chunk_end)`` until it returns ``EV_DONE``.

        Each call runs at most ``chunk`` episodes (``chunk_end`` is the episode count to
        stop at); ``progress(episodes, max_episodes)`` is called after each. ``t0``
        (``time.perf_counter()``) is when learning began, if earlier than this call.
        Returns the final ``STATUS_*``.
        """
        t0 = time.perf_counter() if t0 is None else t0
        ctrl = self.ctrl
        while True:
            chunk_end = min(int(ctrl[C_EPISODE]) + chunk, self.max_episodes)
            ev = kernel(*args, *self.arrays, self.max_episodes, chunk_end)
            if ev == EV_FIRST_SUCCESS and self.first_success_s is None:
                self.first_success_s = time.perf_counter() - t0
            if progress is not None:
                progress(int(ctrl[C_EPISODE]), self.max_episodes)
            if ev == EV_DONE:
                break
        self.learn_s = time.perf_counter() - t0
        return int(ctrl[C_STATUS])

    # -- what the record says ------------------------------------------------------------
    @property
    def episodes(self) -> int:
        return int(self.ctrl[C_EPISODE])

    @property
    def status(self) -> str:
        """``converged``, ``episode-cap`` or ``stalled`` (``running`` before the end)."""
        return STATUS_NAMES.get(int(self.ctrl[C_STATUS]), "running")

    @property
    def succeeded(self) -> bool:
        """True once an episode reached the goal."""
        return bool(np.isfinite(self.times[1]))

    @property
    def history(self) -> np.ndarray:
        """``(K, 2)`` float array of (episode, T [s]) of the recorded successes."""
        h = int(self.ctrl[C_HIST])
        return np.column_stack([self.hist_ep[:h], self.hist_t[:h]])

    def result(self, learner: str, *, state: Any = None, pick: str = "saved",
               reasons: dict[str, str] | None = None, **fields: Any) -> LearnResult:
        """The ``LearnResult`` of the call, after ``drive``.

        Args:
            learner: Registry name (and the subject of the error message).
            state: The learner's state, returned for continuation. If it has an
                attribute ``saved``, a copy of the result's path is stored there.
            pick: ``saved`` — the last saved greedy path, or the fastest success if
                none was saved (topto's SARSA learners); ``best`` — the fastest success.
            reasons: Words for the error message per status (default: the status).
            fields: ``LearnResult`` fields to set instead of the record's.

        Raises:
            LearningError: No episode succeeded.
        """
        if pick not in ("saved", "best"):
            raise ValueError(f"pick must be 'saved' or 'best', got {pick!r}")
        status = self.status
        if pick == "saved" and self.ctrl[C_HAVE_SAVED]:
            path, total = self.saved.copy(), float(self.times[0])
        elif self.succeeded:
            path, total = self.best.copy(), float(self.times[1])
        else:
            why = (reasons or {}).get(status, status)
            raise LearningError(
                f"{learner} found no successful episode in {self.episodes} episodes "
                f"({why}); raise --episodes or check the problem with --learner dp")
        if state is not None and hasattr(state, "saved"):
            state.saved = path.copy()
        first = int(self.ctrl[C_FIRST])
        values = dict(
            learner=learner, path=path, T=total, status=status, episodes=self.episodes,
            learn_s=self.learn_s, first_success_episode=first if first > 0 else None,
            first_success_s=self.first_success_s, history=self.history,
            stall_resets=int(self.ctrl[C_STALL_RESETS]), successes=int(self.ctrl[C_SUCCESSES]),
            state=state)
        values.update(fields)
        return LearnResult(**values)
