"""Helpers for the frozen array-holding dataclasses (validation, read-only copies)."""

from __future__ import annotations

import numpy as np


def frozen_array(value, name: str, *, ndim: int | None = None, shape: tuple | None = None,
                 dtype=np.float64, finite: bool = True) -> np.ndarray:
    """Return a read-only copy of ``value`` after checking its shape.

    ``shape`` may contain ``None`` for a free dimension.
    """
    arr = np.array(value, dtype=dtype, copy=True)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if shape is not None:
        if arr.ndim != len(shape) or any(w is not None and w != a for w, a in zip(shape, arr.shape, strict=True)):
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if finite and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    arr.setflags(write=False)
    return arr
