"""numba, with topto's cache folder set explicitly: every kernel module imports ``njit`` from here.

Compiled kernels go to the user's cache (``$XDG_CACHE_HOME/topto/numba``, else
``~/.cache/topto/numba``), not next to the source: an installed (non-editable) topto
would otherwise leave a ``__pycache__`` folder in site-packages that pip does not remove
and that shadows a later editable install. numba picks a function's cache locator when
the function is decorated, so setting ``numba.config.CACHE_DIR`` here, before any
kernel is decorated, works whatever imported numba first. ``NUMBA_CACHE_DIR`` set by
the user wins.
"""

from __future__ import annotations

import os

import numba
from numba import njit

__all__ = ["njit", "CACHE_DIR"]


def _cache_dir() -> str:
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given:
        return given
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "topto", "numba")


#: Where topto's compiled kernels are cached.
CACHE_DIR = _cache_dir()
numba.config.CACHE_DIR = CACHE_DIR  # type: ignore[attr-defined]  # set at run time, not in numba's stubs
# Worker processes (spawned pools, Dask) inherit the environment: keep them on the same cache.
os.environ.setdefault("NUMBA_CACHE_DIR", CACHE_DIR)
