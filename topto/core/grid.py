"""The discretised phase plane s–ṡ (paper Sec. III-B)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topto.core.arrays import frozen_array

__all__ = ["PhaseGrid"]


@dataclass(frozen=True, eq=False)
class PhaseGrid:
    """An ``N × M`` grid of the phase plane.

    Attributes:
        s: Path parameter at the ``N`` columns, uniform from 0 to 1 [-].
        sd: Pseudo-velocity at the ``M`` rows, uniform from 0 to the MVC maximum [1/s].
    """

    s: np.ndarray
    sd: np.ndarray

    def __post_init__(self):
        s = frozen_array(self.s, "grid s", ndim=1)
        sd = frozen_array(self.sd, "grid sd", ndim=1)
        if s.size < 2 or sd.size < 2:
            raise ValueError("a phase grid needs at least 2 points in s and in sd")
        if s[0] != 0.0 or not np.isclose(s[-1], 1.0) or np.any(np.diff(s) <= 0):
            raise ValueError("grid s must increase from 0 to 1")
        if sd[0] != 0.0 or np.any(np.diff(sd) <= 0):
            raise ValueError("grid sd must increase from 0")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "sd", sd)

    @classmethod
    def uniform(cls, n: int, m: int, sd_max: float) -> "PhaseGrid":
        """Grid with ``n`` columns on [0, 1] and ``m`` rows on [0, ``sd_max``] [1/s]."""
        return cls(np.linspace(0.0, 1.0, n), np.linspace(0.0, sd_max, m))

    @property
    def n(self) -> int:
        """Number of columns (points in s)."""
        return self.s.size

    @property
    def m(self) -> int:
        """Number of rows (points in ṡ)."""
        return self.sd.size

    @property
    def ds(self) -> float:
        """Column spacing Δs [-]."""
        return float(self.s[1] - self.s[0])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n, self.m)
