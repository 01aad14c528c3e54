"""Numba kernels of the ``q-learning`` learner (the hot loops).

Plain arrays only, so that everything compiles with ``cache=True``:

- ``lo, hi``: int32 ``(N−1, M)``, the next-velocity index range of every state
  (``problem.actions``);
- ``feasible``: bool ``(N, M)``, the states that may be visited;
- ``sd``: ``(M,)`` grid pseudo-velocities [1/s]; ``ds``: column spacing [-];
- ``qlo, qhi``: int32 ``(N−1, M)``, the part of ``lo … hi`` that the Q table stores
  (the actions not dead from the start; empty, ``qlo > qhi``, for a dead state);
- ``off``: int64 ``(N−1, M)``: Q(i, j, j') is ``q[off[i, j] + j' − qlo[i, j]]``
  (a ragged table, one float32 per stored action);
- ``v``: float32 ``(N, M)``, V(i, j) = max over the actions of Q(i, j, ·), ``DEAD``
  when every action is dead, 0 at the goal (N−1, 0);
- ``arg``: int32 ``(N−1, M)``, the greedy action: the highest next velocity among
  the maxima, −1 for a dead state.

A dead action has Q = ``DEAD`` = −∞: it is never taken again, and ``max`` skips it.
Q is float32 so that the table of the paper's grids (3–5 million actions) stays in
a 32 MB last-level cache: the backward replay is bound by memory latency. Values
are times of ~1 s, so float32 rounding is ~1e-7 s per update.

The episode record (``ctrl`` counters, saved/best paths, history), its bookkeeping
and the chunked driver are topto's episode API (:mod:`topto.learners.episodes`):
this module holds only what Q-learning does differently — its table, its start,
its choice of action and its update. Random numbers come from
:mod:`topto.learners.rng` (xorshift64*, state in a ``uint64[1]`` array), so that a
learner can stop, keep its state and continue the same stream: seeded runs are
bit-for-bit repeatable. ``njit`` comes from :mod:`topto.core.jit`, which puts
numba's cache in the user's cache folder (an installed package must not write a
``__pycache__`` next to its files).
"""

from __future__ import annotations

import numpy as np

from topto.core.jit import njit
from topto.learners.episodes import (
    C_EPISODE,
    C_STATUS,
    C_STEPS,
    C_SUCCESSES,
    EV_DONE,
    EV_NONE,
    STATUS_CONVERGED,
    STATUS_STALLED,
    Episodes,
    episode_epsilon,
    episode_gate,
    path_time,
    record_success,
)
from topto.learners.qtable import ragged_offsets
from topto.learners.rng import randint as _randint
from topto.learners.rng import seed_state
from topto.learners.rng import uniform as _uniform

# Read by the learner (the status of a run, its success count).
__all__ = ["seed_state", "C_STATUS", "C_SUCCESSES", "STATUS_STALLED"]

DEAD = np.float32(-np.inf)

INIT_OPTIMISTIC = 0
INIT_ZERO = 1


# ---------------------------------------------------------------------------
# The optimistic initialisation
# ---------------------------------------------------------------------------


@njit(cache=True)
def heuristic(lo, hi, feasible, sd, ds):
    """A lower bound h(i, j) on the time to go [s] from every state (∞: provably dead).

    The bound is the exact time to go of a *relaxed* problem in which

    - the next velocity may be anything up to the state's own highest action
      ``hi[i, j]`` (decelerating is free), and every segment is timed at that
      highest velocity;
    - the velocity of column c stays under a braking envelope ``w_c``: the highest
      feasible velocity of the column, and what can still brake to rest at s = 1
      with the column's single largest deceleration ``D_c``
      (``w_c² = w_{c+1}² + 2 Δs D_c``).

    Every true trajectory is a trajectory of the relaxed problem and no faster, so
    h never overestimates (Q starts optimistic) and h = ∞ only where no trajectory
    reaches (N−1, 0). h is consistent (h(s) ≤ Δt + h(s') along every action), so
    the Q-learning updates only ever lower Q. The envelope uses one number per
    column, not the states' own deceleration ranges, so it is loose: on the paper's
    grids h(0, 0) is 3.9% (line) and 5.7% (cosine) below the optimum, and 7 400 /
    11 200 feasible states under the envelope cannot reach the goal. Those dead
    ends, and the time to go, are what the episodes learn.
    """
    n, m = feasible.shape
    top = np.zeros(n)
    for c in range(n):
        for j in range(m - 1, -1, -1):
            if feasible[c, j]:
                top[c] = sd[j]
                break
    w = np.full(n, -1.0)
    w[n - 1] = 0.0 if feasible[n - 1, 0] else -1.0
    for c in range(n - 2, -1, -1):
        if w[c + 1] < 0.0:
            break
        dmax = -np.inf
        for j in range(m):
            if feasible[c, j] and lo[c, j] <= hi[c, j]:
                dmax = max(dmax, (sd[j] * sd[j] - sd[lo[c, j]] * sd[lo[c, j]]) / (2.0 * ds))
        x = w[c + 1] * w[c + 1] + 2.0 * ds * dmax
        if x < 0.0:
            break
        w[c] = min(top[c], np.sqrt(x))
    # Highest velocity index under the envelope of each column (−1: none).
    cap = np.full(n, -1, np.int64)
    for c in range(n):
        if w[c] >= 0.0:
            lim = w[c] * (1.0 + 1e-12)
            for j in range(m - 1, -1, -1):
                if sd[j] <= lim:
                    cap[c] = j
                    break
    cap[n - 1] = 0 if w[n - 1] >= 0.0 else -1
    h = np.full((n, m), np.inf)
    hmin = np.full(m, np.inf)            # prefix minimum of h over j of the next column
    if cap[n - 1] == 0:
        h[n - 1, 0] = 0.0
        hmin[:] = 0.0
    for i in range(n - 2, -1, -1):
        last = i + 1 == n - 1
        row = np.full(m, np.inf)
        for j in range(min(cap[i], m - 1) + 1):
            if not feasible[i, j] or lo[i, j] > hi[i, j]:
                continue
            if last:
                if lo[i, j] <= 0 and sd[j] > 0.0:
                    row[j] = 2.0 * ds / sd[j]
                continue
            top_k = min(hi[i, j], cap[i + 1])
            if top_k >= max(lo[i, j], 1) and hmin[top_k] < np.inf:
                row[j] = 2.0 * ds / (sd[j] + sd[top_k]) + hmin[top_k]
        h[i] = row
        run = np.inf
        for j in range(m):
            run = min(run, row[j])
            hmin[j] = run
    return h


@njit(cache=True)
def _live(i, j, jp, n, feasible, h, init):
    """Is j' an action of (i, j) that is not dead from the start?"""
    if jp == 0 and i + 1 < n - 1:
        return False                     # velocity 0 only into the last column
    if not feasible[i + 1, jp]:
        return False
    if init == INIT_OPTIMISTIC:
        return h[i + 1, jp] < np.inf and h[i, j] < np.inf
    return i + 1 < n - 1 or jp == 0


@njit(cache=True)
def stored_ranges(lo, hi, feasible, h, init):
    """``(qlo, qhi)``: the first and last live action of every state (empty if none)."""
    nseg, m = lo.shape
    n = nseg + 1
    qlo = np.ones((nseg, m), np.int32)
    qhi = np.zeros((nseg, m), np.int32)
    for i in range(nseg):
        for j in range(m):
            if not feasible[i, j]:
                continue
            first = -1
            lastk = -1
            for jp in range(lo[i, j], hi[i, j] + 1):
                if _live(i, j, jp, n, feasible, h, init):
                    if first < 0:
                        first = jp
                    lastk = jp
            if first >= 0:
                qlo[i, j] = first
                qhi[i, j] = lastk
    return qlo, qhi


def make_offsets(qlo, qhi):
    """``(off, size)``: ragged Q-table offsets of the stored ranges, laid out velocity-major
    (``topto.learners.qtable.ragged_offsets``: the backward replay walks a few nearly
    sequential streams of memory)."""
    return ragged_offsets(np.maximum(qhi.astype(np.int64) - qlo + 1, 0))


@njit(cache=True)
def init_q(qlo, qhi, off, feasible, sd, ds, h, init, q):
    """Q at the start: −Δt(j, j') − h(i+1, j') (``INIT_OPTIMISTIC``) or 0 (``INIT_ZERO``);
    −∞ for the actions dead from the start that lie inside a stored range."""
    nseg, m = qlo.shape
    n = nseg + 1
    for i in range(nseg):
        for j in range(m):
            a = qlo[i, j]
            o = off[i, j] - a
            for jp in range(a, qhi[i, j] + 1):
                if not _live(i, j, jp, n, feasible, h, init):
                    q[o + jp] = DEAD
                elif init == INIT_ZERO:
                    q[o + jp] = 0.0
                else:
                    q[o + jp] = -(2.0 * ds / (sd[j] + sd[jp]) + h[i + 1, jp])


@njit(cache=True)
def _rescan(qlo, qhi, off, q, i, j):
    """``(V, arg)`` of state (i, j): the greatest Q, the highest next velocity among ties."""
    a = qlo[i, j]
    o = off[i, j] - a
    best = DEAD
    arg = -1
    for jp in range(qhi[i, j], a - 1, -1):
        x = q[o + jp]
        if x > best:
            best = x
            arg = jp
    return best, arg


@njit(cache=True)
def init_values(qlo, qhi, off, feasible, q, v, arg):
    """V and the greedy action of every state from the Q table."""
    n, m = feasible.shape
    for i in range(n - 1):
        for j in range(m):
            best = DEAD
            a = -1
            if feasible[i, j]:
                best, a = _rescan(qlo, qhi, off, q, i, j)
            v[i, j] = best
            arg[i, j] = a
    for j in range(m):
        v[n - 1, j] = DEAD
    if feasible[n - 1, 0]:
        v[n - 1, 0] = 0.0


@njit(cache=True)
def kill_states(qlo, qhi, off, newly, q, v, arg):
    """Make the states ``newly`` infeasible: the moves into them die (step 2's relearn).

    Only the predecessors of a newly infeasible state are touched (O(M) per state).
    What Q learnt elsewhere stays (the paper's "specialised Q"): values that relied
    on a killed state are still optimistic, and the next episodes correct them.
    """
    n, m = newly.shape
    for i1 in range(1, n):
        for jp in range(m):
            if not newly[i1, jp]:
                continue
            v[i1, jp] = DEAD
            if i1 < n - 1:
                arg[i1, jp] = -1
            i = i1 - 1
            for j in range(m):
                a = qlo[i, j]
                if a <= jp <= qhi[i, j]:
                    k = off[i, j] + jp - a
                    if q[k] != DEAD:
                        q[k] = DEAD
                        if arg[i, j] == jp:
                            best, b = _rescan(qlo, qhi, off, q, i, j)
                            v[i, j] = best
                            arg[i, j] = b


# ---------------------------------------------------------------------------
# Episodes
# ---------------------------------------------------------------------------


@njit(cache=True)
def _explore(qlo, qhi, off, q, i, j, rng):
    """A uniformly random live action of (i, j), or −1 if none (rejection, then exact)."""
    a = qlo[i, j]
    width = qhi[i, j] - a + 1
    if width <= 0:
        return -1
    o = off[i, j] - a
    for _ in range(8):
        jp = a + _randint(rng, width)
        if q[o + jp] != DEAD:
            return jp
    count = 0
    for jp in range(a, a + width):
        if q[o + jp] != DEAD:
            count += 1
    if count == 0:
        return -1
    r = _randint(rng, count)
    for jp in range(a, a + width):
        if q[o + jp] != DEAD:
            if r == 0:
                return jp
            r -= 1
    return -1


@njit(cache=True)
def run_episodes(qlo, qhi, off, q, v, arg, feasible, sd, ds, params, patience, rng, ctrl,
                 saved, best, path, hist_ep, hist_t, times, max_episodes, chunk_end):
    """Run Q-learning episodes until an event.

    ``params`` = (α, γ, ε, tolerance). ``times`` = (T of ``saved`` [s], T of ``best`` [s]).
    An episode walks from (0, 0), ε-greedy on Q, until the goal (N−1, 0) or a dead
    end (a state whose every action is dead); then its transitions are replayed
    backwards, last first, with the Q-learning update

        Q(S, A) ← Q(S, A) + α (−Δt + γ max_a Q(S', a) − Q(S, A)),

    max_a Q(goal, a) = 0; a move into a dead end sets Q(S, A) = −∞ (a certain failure
    on the deterministic grid, not averaged by α). Replaying backwards carries the
    outcome to the start in one episode.

    Learning ends (``STATUS_CONVERGED``) after ``patience`` greedy successes in a row
    along the same path, or, when ``tolerance > 0``, once the best trajectory is within
    ``tolerance`` of the bound −V(0, 0) (valid for γ = 1 and an optimistic start);
    ``STATUS_STALLED`` when the start state is dead. The record arrays (``ctrl`` …
    ``times``) and the returned ``EV_*`` code are topto's episode API
    (:mod:`topto.learners.episodes`), so ``Episodes.drive`` runs this kernel.
    """
    n = feasible.shape[0]
    alpha, gamma, eps0, tol = params[0], params[1], params[2], params[3]
    episode = ctrl[C_EPISODE]
    steps = ctrl[C_STEPS]
    while True:
        if arg[0, 0] < 0:
            # Dead ends are certain (they follow from the grid alone), so a dead
            # start state means that no trajectory reaches the goal.
            ctrl[C_STATUS] = STATUS_STALLED
            event = EV_DONE
            break
        if tol > 0.0 and times[1] <= -float(v[0, 0]) * (1.0 + tol):
            ctrl[C_STATUS] = STATUS_CONVERGED
            event = EV_DONE
            break
        event = episode_gate(ctrl, episode, max_episodes, chunk_end)
        if event != EV_NONE:
            break
        episode += 1
        eps = episode_epsilon(ctrl, eps0)
        # Forward: act ε-greedily until the goal or a dead end.
        i = 0
        j = 0
        path[0] = 0
        while i < n - 1:
            if eps > 0.0 and _uniform(rng) < eps:
                a = _explore(qlo, qhi, off, q, i, j, rng)
            else:
                a = arg[i, j]
            if a < 0:
                break                                # dead end
            i += 1
            j = a
            path[i] = j
        steps += i
        success = i == n - 1 and j == 0 and v[n - 1, 0] == 0.0
        # Backward replay of the episode's transitions, last first.
        for k in range(i - 1, -1, -1):
            jk = path[k]
            jn = path[k + 1]
            vn = v[k + 1, jn]
            idx = off[k, jk] + jn - qlo[k, jk]
            if vn == DEAD:
                new = DEAD
            else:
                target = -2.0 * ds / (sd[jk] + sd[jn]) + gamma * vn
                old = float(q[idx])
                new = np.float32(old + alpha * (target - old))
            q[idx] = new
            cur = v[k, jk]
            if new != DEAD and (new > cur or (new == cur and jn > arg[k, jk])):
                v[k, jk] = new
                arg[k, jk] = jn
            elif jn == arg[k, jk] and new < cur:
                bv, ba = _rescan(qlo, qhi, off, q, k, jk)
                v[k, jk] = bv
                arg[k, jk] = ba
        if not success:
            continue
        # An exploring success makes the next episodes greedy; ``patience`` greedy
        # successes in a row along one path converge; a new greedy path resumes
        # exploration (if ε > 0).
        event = record_success(ctrl, saved, best, path, hist_ep, hist_t, times, episode,
                               path_time(path, sd, ds), eps > 0.0, patience, eps0 > 0.0)
        if event != EV_NONE:
            break
    ctrl[C_EPISODE] = episode
    ctrl[C_STEPS] = steps
    return event


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel on a tiny problem."""
    n, m = 4, 3
    lo = np.zeros((n - 1, m), np.int32)
    hi = np.full((n - 1, m), m - 1, np.int32)
    feasible = np.ones((n, m), np.bool_)
    feasible[-1, 1:] = False
    sd = np.linspace(0.0, 1.0, m)
    # topto's problems hand out read-only arrays, which numba compiles apart.
    for a in (lo, hi, feasible, sd):
        a.flags.writeable = False
    ds = 1.0 / (n - 1)
    h = heuristic(lo, hi, feasible, sd, ds)
    for init in (INIT_OPTIMISTIC, INIT_ZERO):
        qlo, qhi = stored_ranges(lo, hi, feasible, h, init)
        off, size = make_offsets(qlo, qhi)
        q = np.empty(size, np.float32)
        init_q(qlo, qhi, off, feasible, sd, ds, h, init, q)
        v = np.empty((n, m), np.float32)
        arg = np.empty((n - 1, m), np.int32)
        init_values(qlo, qhi, off, feasible, q, v, arg)
        run = Episodes(n, 10)
        run_episodes(qlo, qhi, off, q, v, arg, feasible, sd, ds, np.array([1.0, 1.0, 0.1, 0.0]), 2,
                     seed_state(0), *run.arrays, 10, 10)
        newly = np.zeros((n, m), np.bool_)
        newly[1, 2] = True
        kill_states(qlo, qhi, off, newly, q, v, arg)
