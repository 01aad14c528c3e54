"""The numba kernel that turns constraint rows into each state's range of next velocities."""

from __future__ import annotations

import math

import numpy as np

from topto.core.jit import njit

__all__ = ["action_ranges"]


@njit(cache=True)
def action_ranges(a, b, lower, upper, lam, sd, ds):
    """Index ranges of feasible next velocities; see ``ConstraintSet.action_table``.

    ``a, b, lower, upper`` have shape ``(N−1, L, R)``: the rows at fraction ``lam[l]``
    of segment k. Rounding is inward with a 1e-9 index tolerance, so that exact
    grid values (e.g. ``x1 = x0``, cruising) are not lost to floating-point noise.
    """
    nseg, nlam, nrow = a.shape
    m = sd.size
    dsd = sd[1] - sd[0]
    inv2ds = 1.0 / (2.0 * ds)
    lo = np.empty((nseg, m), np.int32)
    hi = np.empty((nseg, m), np.int32)
    for k in range(nseg):
        for j in range(m):
            x0 = sd[j] * sd[j]
            xl = 0.0
            xh = np.inf
            ok = True
            for li in range(nlam):
                lv = lam[li]
                for r in range(nrow):
                    c1 = a[k, li, r] * inv2ds + b[k, li, r] * lv
                    c0 = -a[k, li, r] * inv2ds + b[k, li, r] * (1.0 - lv)
                    rl = lower[k, li, r] - c0 * x0
                    ru = upper[k, li, r] - c0 * x0
                    if c1 > 0.0:
                        xl = max(xl, rl / c1)
                        xh = min(xh, ru / c1)
                    elif c1 < 0.0:
                        xl = max(xl, ru / c1)
                        xh = min(xh, rl / c1)
                    elif rl > 0.0 or ru < 0.0:
                        ok = False
            if not ok or xl > xh:
                lo[k, j] = 1
                hi[k, j] = 0
                continue
            jl = math.ceil(math.sqrt(xl) / dsd - 1e-9)
            if xh == np.inf:
                jh = m - 1
            else:
                jh = math.floor(math.sqrt(xh) / dsd + 1e-9)
            lo[k, j] = max(jl, 0)
            hi[k, j] = min(jh, m - 1)
    return lo, hi
