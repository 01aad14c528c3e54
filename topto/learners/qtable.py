"""The ragged Q table of the phase-plane learners, laid out for numba kernels (public API).

A state (i, j) — column i of N, pseudo-velocity row j of M — has the actions
``lo[i, j] … hi[i, j]`` (next-velocity indices, ``problem.actions``; none when
``lo > hi``). Only those are stored: the table is one flat array, and every state of
the columns 0 … N−2 owns a *block* of it that starts at ``offsets[i, j]``.

Block layout (float64, ``make_blocks``)::

    blk[o + B_LO]     lowest next-velocity index in range         (integer, stored exactly)
    blk[o + B_HI]     highest next-velocity index in range        (integer)
    blk[o + B_TOP]    highest action that may still have Q ≥ 0    (integer; a cache, see below)
    blk[o + B_FEAS]   1.0 if the state may be visited, else 0.0   (refreshed by ``set_feasible``)
    blk[o + B_HEAD + (hi − j')]   Q(i, j, j') for j' = hi, hi−1, …, lo

with ``o = offsets[i, j]``. Q is dimensionless for topto's SARSA learners (rewards are
pseudo-velocity sums, paper eq. 5); a learner may store any value it likes there.
Integers are stored as floats, exactly (< 2⁵³). ``B_TOP`` starts at ``hi``; a learner
that never takes an action with Q < 0 may lower it as actions turn negative, so that
exploiting the highest allowed action is amortised O(1) (``topto.learners._kernels``).

Why one block per state: a step reads the state it lands in and, almost always, the
Q of its highest actions, which follow the header in the same or the next cache line.
The hot loop is bound by memory latency, so one block (plus the small ``offsets``
table, which stays in cache) instead of scattered arrays is what makes it fast.

Blocks are laid out velocity-major (``ragged_offsets``): (i, j) is followed by
(i+1, j). An episode moves to column i+1 at a nearby j, so its accesses run along a
few nearly sequential streams that the hardware prefetcher follows. A learner with a
table of its own (another dtype, no header) can use ``ragged_offsets`` alone.

Array shapes: ``lo, hi`` int32 ``(N−1, M)``; ``offsets`` int64 ``(N−1, M)``;
``feasible`` bool ``(N, M)`` (its last column is not stored: no action leaves it).
"""

from __future__ import annotations

import numpy as np

from topto.core.jit import njit

__all__ = ["B_LO", "B_HI", "B_TOP", "B_FEAS", "B_HEAD",
           "ragged_offsets", "make_blocks", "fill_headers", "set_feasible", "q_values"]

B_LO = 0       # lowest next-velocity index in range
B_HI = 1       # highest next-velocity index in range
B_TOP = 2      # highest action that may still have Q ≥ 0 (see _kernels._choose)
B_FEAS = 3     # 1.0 if the state may be visited (refreshed by set_feasible)
B_HEAD = 4     # header length; Q(j') is at offset + B_HEAD + (hi − j')


def ragged_offsets(size: np.ndarray) -> tuple[np.ndarray, int]:
    """``(offsets, total)``: where each state's block of ``size[i, j]`` entries starts.

    Velocity-major: the block of (i, j) is followed by that of (i+1, j).
    ``offsets`` is int64 of the shape of ``size``; ``total`` the table's length.
    """
    order = np.asarray(size, np.int64).T.ravel()
    ends = np.cumsum(order)
    offsets = np.ascontiguousarray((ends - order).reshape(size.shape[::-1]).T)
    return offsets, int(ends[-1]) if ends.size else 0


def make_blocks(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Allocate ``(offsets, blk)`` for the action table ``lo, hi`` (Q = 0, top = hi, feasible 0).

    Call ``set_feasible`` before learning. ``blk`` is allocated by NumPy, not inside
    numba: NumPy asks the kernel for transparent huge pages on large arrays, which
    removes most TLB misses of the random accesses into a table of tens of MB (numba's
    allocator does not).
    """
    size = B_HEAD + np.maximum(hi.astype(np.int64) - lo + 1, 0)
    offsets, total = ragged_offsets(size)
    blk = np.zeros(total)
    fill_headers(offsets, blk, lo, hi)
    return offsets, blk


@njit(cache=True)
def fill_headers(offsets, blk, lo, hi):
    """Write ``B_LO``, ``B_HI`` and ``B_TOP`` (= hi) of every block."""
    nseg, m = lo.shape
    for i in range(nseg):
        for j in range(m):
            o = offsets[i, j]
            blk[o + B_LO] = lo[i, j]
            blk[o + B_HI] = hi[i, j]
            blk[o + B_TOP] = hi[i, j]


@njit(cache=True)
def set_feasible(offsets, blk, feasible):
    """Copy the feasible-state mask (columns 0 … N−2) into the blocks' ``B_FEAS``."""
    nseg, m = offsets.shape
    for i in range(nseg):
        for j in range(m):
            blk[offsets[i, j] + B_FEAS] = 1.0 if feasible[i, j] else 0.0


@njit(cache=True)
def q_values(offsets, blk, i, j):
    """Q of the actions lo … hi of state (i, j), in increasing j' (a copy, for inspection)."""
    o = offsets[i, j]
    lo = int(blk[o + B_LO])
    hi = int(blk[o + B_HI])
    out = np.empty(max(hi - lo + 1, 0))
    for jp in range(lo, hi + 1):
        out[jp - lo] = blk[o + B_HEAD + hi - jp]
    return out
