"""A seeded random generator for numba kernels (public: plugin learners may use it).

The state is a one-element ``uint64`` array (xorshift64*), so a kernel can carry it
in and out and a learner can save it in its state to continue the same stream:

    from topto.learners.rng import seed_state, uniform, randint

    rng = seed_state(seed)          # in Python or in a kernel
    @njit(cache=True)
    def pick(rng, n):
        return randint(rng, n)      # 0 … n−1

Same seed, same numbers, on every machine.
"""

from __future__ import annotations

import numpy as np

from topto.core.jit import njit

__all__ = ["seed_state", "next_u64", "uniform", "randint"]


@njit(cache=True)
def next_u64(rng):
    """The next 64-bit value of the stream ``rng`` (advanced in place)."""
    x = rng[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[0] = x
    return x * np.uint64(2685821657736338717)


@njit(cache=True)
def uniform(rng):
    """A float in [0, 1) with 53 random bits."""
    return (next_u64(rng) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def randint(rng, n):
    """An integer in 0 … n−1."""
    return min(int(uniform(rng) * n), n - 1)


@njit(cache=True)
def seed_state(seed):
    """A non-zero generator state from an integer seed ≥ 0 (splitmix64 scrambling)."""
    rng = np.empty(1, np.uint64)
    z = np.uint64(seed) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    if z == np.uint64(0):
        z = np.uint64(1)
    rng[0] = z
    return rng
