"""Numba kernels of the phase-plane learners (the hot loops).

Everything here works on plain arrays so that it compiles with ``cache=True``:

- ``lo, hi``: int32 ``(N−1, M)``, the next-velocity index range of every state;
- ``feasible``: bool ``(N, M)``, states that may be visited (MVC, last column,
  states marked from measurements);
- ``sd``: ``(M,)`` grid pseudo-velocities [1/s]; ``ds``: column spacing [-];
- ``offsets, blk``: the ragged Q table, one block of header and Q per state
  (layout in :mod:`topto.learners.qtable`);
- ``ctrl, saved, best, …``: the episode record and its counters, and the
  bookkeeping every episodic learner shares (:mod:`topto.learners.episodes`).

Random numbers come from a xorshift64* generator whose state lives in a
``uint64[1]`` array, so a learner can stop, save its state and continue with
the same stream: seeded runs are bit-for-bit repeatable.
"""

from __future__ import annotations

import numpy as np

from topto.core.jit import njit
from topto.core.ranges import action_ranges
from topto.learners.episodes import (
    C_EPISODE,
    C_FIRST,
    C_GREEDY,
    C_SIZE,
    C_STALL_RESETS,
    C_STATUS,
    C_STEPS,
    EV_DONE,
    EV_NONE,
    STATUS_STALLED,
    episode_epsilon,
    episode_gate,
    path_time,
    record_success,
)
from topto.learners.qtable import B_FEAS, B_HEAD, B_HI, B_LO, B_TOP, make_blocks, q_values, set_feasible
from topto.learners.rng import randint as _randint
from topto.learners.rng import seed_state
from topto.learners.rng import uniform as _uniform

# ---------------------------------------------------------------------------
# Grid optimum (dynamic programming)
# ---------------------------------------------------------------------------


@njit(cache=True, fastmath={"nsz", "arcp", "contract", "reassoc"})
def dp_solve(lo, hi, feasible, sd, ds):
    """Exact minimum-time path on the grid by a backward pass.

    Uses the learners' action rules: velocity index 0 is an action only into the
    last column, where (N−1, 0) is the only goal. Returns ``(T, path, reach)``:
    T [s] (``inf`` if the goal cannot be reached), the velocity index of each
    column (``-1`` if none) and ``reach``, the last column reachable from (0, 0).
    """
    n, m = feasible.shape
    dt_scale = 2.0 * ds / (sd[1] - sd[0])
    inv = np.empty(2 * m)
    inv[0] = np.inf
    for k in range(1, 2 * m):
        inv[k] = 1.0 / k
    cost = np.full((n, m), np.inf)
    nxt = np.full((n, m), -1, np.int32)
    if feasible[n - 1, 0]:
        cost[n - 1, 0] = 0.0
    # Finite-cost rows of the next column lie in [fmin, fmax]: clipping the
    # action range to it skips next states that cannot reach the goal.
    fmin = 0
    fmax = 0
    for i in range(n - 2, -1, -1):
        last = i + 1 == n - 1
        cur_min = m
        cur_max = -1
        for j in range(m):
            if not feasible[i, j]:
                continue
            a = lo[i, j]
            b = hi[i, j]
            if last:
                if a <= 0 <= b and sd[j] > 0.0 and cost[n - 1, 0] == 0.0:
                    cost[i, j] = 2.0 * ds / sd[j]
                    nxt[i, j] = 0
                    cur_min = min(cur_min, j)
                    cur_max = max(cur_max, j)
                continue
            start = max(a, 1, fmin)
            b = min(b, fmax)
            if start > b:
                continue
            # Two passes: a branch-free min (vectorised; an unreachable next
            # state has cost inf and so gives t = inf), then the arg-min.
            # Segment time 2Δs / (ṡ_j + ṡ_j') = 2Δs / (h (j + j')) with the
            # uniform row spacing h: a table of 1/k avoids a division per action.
            seg_inv = inv[j + start:j + b + 1]
            seg_cost = cost[i + 1, start:b + 1]
            best = np.inf
            for k in range(seg_cost.size):
                t = dt_scale * seg_inv[k] + seg_cost[k]
                best = t if t < best else best
            if best < np.inf:
                for k in range(seg_cost.size):
                    if dt_scale * seg_inv[k] + seg_cost[k] == best:
                        nxt[i, j] = start + k
                        break
                cost[i, j] = best
                cur_min = min(cur_min, j)
                cur_max = max(cur_max, j)
        fmin = cur_min
        fmax = cur_max
    path = np.full(n, -1, np.int32)
    # The reachable set is only needed to explain a failure.
    reach = n - 1 if cost[0, 0] < np.inf else _forward_reach(lo, hi, feasible)
    total = np.inf
    if cost[0, 0] < np.inf:
        j = 0
        total = 0.0
        for i in range(n):
            path[i] = j
            if i < n - 1:
                jn = nxt[i, j]
                total += 2.0 * ds / (sd[j] + sd[jn])   # T as the learners add it up
                j = jn
    return total, path, reach


@njit(cache=True)
def _forward_reach(lo, hi, feasible):
    """Last column index that some action sequence from (0, 0) reaches."""
    n, m = feasible.shape
    cur = np.zeros(m, np.bool_)
    cur[0] = feasible[0, 0]
    last = 0 if cur[0] else -1
    for i in range(n - 1):
        new = np.zeros(m, np.bool_)
        anyr = False
        for j in range(m):
            if not cur[j]:
                continue
            start = lo[i, j] if i + 1 == n - 1 else max(lo[i, j], 1)
            for jp in range(start, hi[i, j] + 1):
                if feasible[i + 1, jp]:
                    new[jp] = True
                    anyr = True
        if not anyr:
            break
        cur = new
        last = i + 1
    return last


# ---------------------------------------------------------------------------
# SARSA / TOPTO-SARSA episodes
# ---------------------------------------------------------------------------

MODE_SARSA = 0
MODE_TOPTO = 1


@njit(cache=True)
def _choose(i, j, eps, mode, offsets, blk, n, rng):
    """Next velocity index from state (i, j), or −1 when no action is allowed.

    Rules (DESIGN.md §1): only actions with Q ≥ 0 are candidates, in exploration
    and exploitation alike; velocity 0 is an action only into the last column,
    where the goal (N−1, 0) is taken whenever it is in range (eq. 6, third case).

    ``B_TOP`` caches the highest action index that may still have Q ≥ 0. An action
    with Q < 0 is never taken again, so its Q never rises again (only the stall
    guard resets it): the cache only moves down, and exploitation is amortised
    O(1) instead of a scan of the whole range.
    """
    o = offsets[i, j]
    a = int(blk[o + B_LO])
    hi = int(blk[o + B_HI])
    qo = o + B_HEAD + hi               # Q(j') = blk[qo − j']
    if i + 1 == n - 1:
        if a <= 0 <= hi and blk[qo] >= 0.0:
            return 0
    a = max(a, 1)
    b = int(blk[o + B_TOP])
    if b >= a and blk[qo - b] < 0.0:
        while b >= a and blk[qo - b] < 0.0:
            b -= 1
        blk[o + B_TOP] = b
    if a > b:
        return -1
    if eps > 0.0 and _uniform(rng) < eps:
        # Uniform over the candidates: rejection sampling in [a, b], with an
        # exact count as a fallback (both give the same distribution).
        width = b - a + 1
        for _ in range(8):
            jp = a + _randint(rng, width)
            if blk[qo - jp] >= 0.0:
                return jp
        count = 0
        for jp in range(a, b + 1):
            if blk[qo - jp] >= 0.0:
                count += 1
        r = _randint(rng, count)
        for jp in range(a, b + 1):
            if blk[qo - jp] >= 0.0:
                if r == 0:
                    return jp
                r -= 1
        return -1
    if mode == MODE_TOPTO:
        # Improved ε-greedy (eq. 6): exploit the greatest pseudo-velocity.
        return b
    # Classical ε-greedy (eq. 4): exploit the greatest Q, ties broken at random.
    best = -1
    bq = -np.inf
    ties = 0
    for jp in range(a, b + 1):
        v = blk[qo - jp]
        if v < 0.0:
            continue
        if v > bq:
            bq = v
            best = jp
            ties = 1
        elif v == bq:
            ties += 1
            if _randint(rng, ties) == 0:
                best = jp
    return best


@njit(cache=True)
def run_episodes(offsets, blk, feasible, sd, ds, params, mode, backprop, stall_guard, rng,
                 scratch_q, ctrl, saved, best, scratch_path, hist_ep, hist_t, times,
                 max_episodes, chunk_end):
    """Run episodes of SARSA (Alg. 2) or TOPTO-SARSA (Alg. 3) until an event.

    ``params`` = (α, γ, ρ, ε₀). ``times`` = (T of ``saved`` [s], T of ``best`` [s]).
    Returns an ``EV_*`` code: a chunk of episodes ended (``chunk_end``), the first
    success happened (so the caller can time it), or learning is over (status in
    ``ctrl``: converged, episode cap or stalled).
    """
    n, m = feasible.shape
    alpha, gamma, rho, eps0 = params[0], params[1], params[2], params[3]
    episode = ctrl[C_EPISODE]
    steps = ctrl[C_STEPS]
    while True:
        event = episode_gate(ctrl, episode, max_episodes, chunk_end)
        if event != EV_NONE:
            break
        episode += 1
        eps = episode_epsilon(ctrl, eps0)
        i = 0
        j = 0
        act = _choose(0, 0, eps, mode, offsets, blk, n, rng)
        if act < 0:
            # Start-state stall (DESIGN.md §1 pitfall 5): every action from (0, 0)
            # has Q < 0, so no episode can ever start again.
            o = offsets[0, 0]
            width = int(blk[o + B_HI]) - int(blk[o + B_LO]) + 1
            if width <= 0 or not stall_guard:
                ctrl[C_STATUS] = STATUS_STALLED
                event = EV_DONE
                break
            for kq in range(width):
                if blk[o + B_HEAD + kq] < 0.0:
                    blk[o + B_HEAD + kq] = 0.0
            blk[o + B_TOP] = blk[o + B_HI]
            ctrl[C_STALL_RESETS] += 1
            continue
        k = 0
        success = False
        while True:
            steps += 1
            o = offsets[i, j]
            qc = o + B_HEAD + int(blk[o + B_HI]) - act
            scratch_q[k] = qc
            scratch_path[k] = j
            ni = i + 1
            nj = act
            r = sd[j] + sd[nj]                      # reward, eq. (5)
            failed = False
            if ni == n - 1:
                failed = nj != 0 or not feasible[ni, 0]
            else:
                failed = blk[offsets[ni, nj] + B_FEAS] == 0.0
            if failed:
                pass
            elif ni == n - 1:
                # Goal (N−1, 0): Q(terminal, ·) = 0.
                blk[qc] += alpha * (r - blk[qc])
                scratch_path[ni] = 0
                success = True
                break
            else:
                act2 = _choose(ni, nj, eps, mode, offsets, blk, n, rng)
                if act2 < 0:
                    # Dead end: no action with Q ≥ 0. The paper sets
                    # Q(S_{k+1}, A_{k+1}) = 0 and ends the episode; we also give
                    # the penalty so that the dead end is learnt (pitfall 1).
                    failed = True
                else:
                    on = offsets[ni, nj]
                    qn = on + B_HEAD + int(blk[on + B_HI]) - act2
                    blk[qc] += alpha * (r + gamma * blk[qn] - blk[qc])
                    i = ni
                    j = nj
                    act = act2
                    k += 1
            if failed:
                pen = -r                            # penalty, eq. (5)
                blk[qc] += alpha * (pen - blk[qc])
                if backprop:
                    # Eq. (7) / Alg. 3 lines 15–16, applied to Q(S_i, A_i)
                    # for every step i of the episode (pitfall 3).
                    f = 1.0
                    for kk in range(k, -1, -1):
                        blk[scratch_q[kk]] += f * pen
                        f *= rho
                break
        if not success:
            continue
        # Trajectory time, summed only for successes (a division per step costs);
        # Alg. 3 lines 23–30: two identical greedy successes in a row converge, a new
        # greedy path is saved and exploration resumes.
        event = record_success(ctrl, saved, best, scratch_path, hist_ep, hist_t, times, episode,
                               path_time(scratch_path, sd, ds), ctrl[C_GREEDY] == 0, 2, True)
        if event != EV_NONE:
            break
    ctrl[C_EPISODE] = episode
    ctrl[C_STEPS] = steps
    return event


# ---------------------------------------------------------------------------
# topto-sarsa-plus: greedy highest pseudo-velocity with exact dead-end backups
# ---------------------------------------------------------------------------


@njit(cache=True)
def greedy_viable(lo, hi, feasible, top, dead, path):
    """Walk from (0, 0) taking the highest action whose next state is not a proven dead end.

    ``top[i, j]`` is the highest action of (i, j) that may still be taken (the actions
    above it have a negative Q); ``dead[i, j]`` marks states with no action left. Both
    are updated in place and only ever decrease, so a later call on a problem with
    fewer feasible states goes on from them. A state left with no action is a failed
    episode: it becomes dead, which takes the action into it from its predecessor, and
    the walk goes on from that predecessor — the steps before it would be repeated
    exactly. Each action is crossed out at most once in all calls together.

    Velocity index 0 is an action only into the last column, whose only goal is (N−1, 0).
    Returns ``(found, reach, failures)``: when found, ``path`` holds the velocity index
    at each column; else ``reach`` is the last column reachable from (0, 0) (−1 if it
    is infeasible), to say where the reachable set ends.
    ``failures`` is the number of dead ends found.
    """
    n, m = feasible.shape
    failures = 0
    if not feasible[0, 0]:
        return False, -1, failures
    if dead[0, 0]:
        return False, _forward_reach(lo, hi, feasible), failures
    i = 0
    j = 0
    path[0] = 0
    while i < n - 1:
        last = i + 1 == n - 1
        t = top[i, j]
        a = lo[i, j] if last else max(lo[i, j], 1)
        while t >= a:
            if feasible[i + 1, t] and not dead[i + 1, t] and (not last or t == 0):
                break
            t -= 1
        top[i, j] = t
        if t < a:
            dead[i, j] = True
            failures += 1
            if i == 0:
                # States dead from earlier calls are not entered again, so the walk's
                # depth may fall short of the reachable set: measure it.
                return False, _forward_reach(lo, hi, feasible), failures
            i -= 1
            j = path[i]
            continue
        i += 1
        j = t
        path[i] = j
    return True, n - 1, failures


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` read-only, as a :class:`~topto.core.problem.PhaseProblem` holds its arrays."""
    a.setflags(write=False)
    return a


def warm_up() -> None:
    """Compile (or load from the cache) every kernel on a tiny problem.

    Called before learning is timed, so that learning times exclude numba's
    compilation (seconds on a fresh install, ~0.2 s from the cache). numba compiles
    once per argument type, and an array's type includes whether it is read-only: the
    arrays a problem holds (grid, action table, feasible states, constraint rows) are
    frozen, so they are frozen here too, or the first real call compiles again inside
    the learning time (0.8 s of "step 1: learning time" on a fresh install).
    """
    n, m = 4, 3
    lam = np.linspace(0.0, 1.0, 3)
    rows = np.zeros((n - 1, lam.size, 2))
    sd = _frozen(np.linspace(0.0, 1.0, m))
    action_ranges(_frozen(rows + 1.0), _frozen(rows.copy()), _frozen(rows - 1.0), _frozen(rows + 1.0),
                  lam, sd, 1.0 / 3)
    lo = _frozen(np.zeros((n - 1, m), np.int32))
    hi = _frozen(np.full((n - 1, m), m - 1, np.int32))
    feasible = _frozen(np.ones((n, m), np.bool_))
    dp_solve(lo, hi, feasible, sd, 1.0 / 3)
    _forward_reach(lo, hi, feasible)
    greedy_viable(lo, hi, feasible, hi.copy(), np.zeros((n, m), np.bool_), np.zeros(n, np.int32))
    offsets, blk = make_blocks(lo, hi)
    set_feasible(offsets, blk, feasible)
    q_values(offsets, blk, 0, 0)
    ctrl = np.zeros(C_SIZE, np.int64)
    ctrl[C_FIRST] = -1
    for mode, backprop in ((MODE_SARSA, False), (MODE_TOPTO, True)):
        run_episodes(offsets, blk, feasible, sd, 1.0 / 3, np.array([0.8, 0.8, 0.8, 0.4]), mode,
                     backprop, True, seed_state(0), np.zeros(n, np.int64), ctrl.copy(),
                     np.zeros(n, np.int32), np.zeros(n, np.int32), np.zeros(n, np.int32),
                     np.zeros(4, np.int64), np.zeros(4), np.array([np.inf, np.inf]), 10, 10)
