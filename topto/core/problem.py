"""The phase-plane learning problem: grid, action ranges and feasible states."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from topto.core.arrays import frozen_array
from topto.core.checks import is_number
from topto.core.constraints import ActionTable, ConstraintSet
from topto.core.errors import ConfigError, GridTooLargeError
from topto.core.grid import PhaseGrid

__all__ = ["PhaseProblem", "build_problem", "available_memory", "check_grid_fits",
           "parse_grid", "problem_on", "boundary_velocities"]

#: Bytes per grid state of the tables built before the action count is known
#: (action ranges, offsets, masks, value function).
BYTES_PER_STATE = 48
#: Bytes per grid column (path derivatives, MVC, constraint rows, output files).
BYTES_PER_COLUMN = 2048


@dataclass(frozen=True, eq=False)
class PhaseProblem:
    """What a learner sees: the grid, the action ranges and the feasible states.

    Attributes:
        grid: The phase grid.
        actions: Kinematic next-velocity index ranges of every state.
        feasible: Boolean ``(N, M)``: states that may be visited. It already
            excludes the last column but (N−1, 0), states above the MVC and
            ``marked`` states.
        marked: Boolean ``(N, M)``: states made infeasible by measurements.
        constraints: The constraint rows of the problem (None: not known), for a continuous solve on
            them (:mod:`topto.core.topp`); the action ranges were built from them, except after
            :meth:`with_rows`, which keeps the table it had.
        boundary: ``(ṡ at s = 0, ṡ at s = 1)`` [1/s] of the time law (``--start-velocity``,
            ``--end-velocity``); ``(0, 0)``: from rest to rest. The grid's paths always run from
            rest to rest: a moving boundary is solved continuously on :attr:`constraints`
            (:meth:`~topto.learners.base.LearnResult.refined`).
    """

    grid: PhaseGrid
    actions: ActionTable
    feasible: np.ndarray
    marked: np.ndarray
    constraints: ConstraintSet | None = None
    boundary: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        shape = self.grid.shape
        object.__setattr__(self, "feasible", frozen_array(self.feasible, "feasible", shape=shape, dtype=bool))
        object.__setattr__(self, "marked", frozen_array(self.marked, "marked", shape=shape, dtype=bool))
        if self.actions.lo.shape != (shape[0] - 1, shape[1]):
            raise ValueError("action table does not match the grid")
        object.__setattr__(self, "boundary", boundary_velocities(self.boundary))

    @property
    def moving_ends(self) -> bool:
        """The time law starts or ends moving (a boundary velocity > 0)."""
        return self.boundary != (0.0, 0.0)

    def with_marked(self, marked: np.ndarray) -> "PhaseProblem":
        """The same problem with further states marked infeasible (paper step 2)."""
        marked = np.asarray(marked, dtype=bool) | self.marked
        return PhaseProblem(self.grid, self.actions, self.feasible & ~marked, marked, self.constraints, self.boundary)

    def with_constraints(self, constraints: ConstraintSet | None) -> "PhaseProblem":
        """The same grid and marks with new constraint rows (None: this problem), :func:`problem_on`."""
        return self if constraints is None else problem_on(constraints, self.grid, self.marked, self.boundary)

    def with_rows(self, constraints: ConstraintSet | None) -> "PhaseProblem":
        """The same grid, marks and action table with new constraint rows, for a continuous solve on
        them (:func:`~topto.core.topp.time_optimal`): no grid learner runs on this problem, so the
        table (seconds to build on the paper's grids) is not rebuilt."""
        return self if constraints is None else PhaseProblem(self.grid, self.actions, self.feasible, self.marked,
                                                             constraints, self.boundary)

    @property
    def action_count(self) -> int:
        """Number of (state, action) pairs in the ranges (Q-table entries)."""
        return int(np.maximum(self.actions.hi.astype(np.int64) - self.actions.lo + 1, 0).sum())


def boundary_velocities(value) -> tuple[float, float]:
    """``(ṡ at s = 0, ṡ at s = 1)`` [1/s] as two floats, from any pair of finite real numbers ≥ 0
    (never bools): a problem's, a solve's or a run directory's (:attr:`PhaseProblem.boundary`).

    Raises:
        ValueError: ``value`` is not such a pair.
    """
    pair = tuple(value) if isinstance(value, (list, tuple, np.ndarray)) else ()
    if len(pair) != 2 or not all(is_number(v) and v >= 0.0 for v in pair):
        raise ValueError(f"boundary velocities must be two numbers, finite and >= 0, got {value!r}")
    return float(pair[0]), float(pair[1])


def parse_grid(text: str) -> tuple[int, int]:
    """Parse ``"NxM"`` (e.g. ``"350x500"``) into ``(N, M)``."""
    parts = str(text).lower().replace("×", "x").split("x")
    try:
        n, m = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"grid '{text}' is not of the form NxM, e.g. 350x500") from None
    if n < 3 or m < 2:
        raise ConfigError(f"grid {n}x{m} is too small: need N ≥ 3 and M ≥ 2")
    return n, m


def available_memory() -> int:
    """Bytes of memory available to this process (MemAvailable, else physical)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _human(nbytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if nbytes < 1024:
            return f"{nbytes:.1f} {unit}"
        nbytes /= 1024
    return f"{nbytes:.1f} PiB"


def check_grid_fits(n: int, m: int, extra_bytes: int = 0, what: str = "its state tables") -> None:
    """Refuse a grid whose tables would not fit in half the available memory."""
    need = n * m * BYTES_PER_STATE + n * BYTES_PER_COLUMN + extra_bytes
    have = available_memory()
    if need > have // 2:
        raise GridTooLargeError(
            f"grid {n}x{m} needs about {_human(need)} for {what}, but only "
            f"{_human(have)} is available; use a smaller --grid")


def build_problem(constraints: ConstraintSet, n: int, m: int,
                  marked: np.ndarray | None = None, boundary=(0.0, 0.0)) -> PhaseProblem:
    """Discretise the phase plane of ``constraints`` into an ``n × m`` grid.

    The ṡ axis spans 0 to the maximum of the MVC over the columns (paper Sec. III-B);
    ``boundary``: :attr:`PhaseProblem.boundary`.
    """
    check_grid_fits(n, m)
    s = np.linspace(0.0, 1.0, n)
    mvc = constraints.mvc(s)
    finite = mvc[np.isfinite(mvc)]
    if finite.size == 0 or finite.max() <= 0:
        raise ConfigError("the constraints bound no pseudo-velocity: the MVC is infinite or zero everywhere")
    return problem_on(constraints, PhaseGrid(s, np.linspace(0.0, float(finite.max()), m)), marked, boundary)


def problem_on(constraints: ConstraintSet, grid: PhaseGrid, marked: np.ndarray | None = None,
               boundary=(0.0, 0.0)) -> PhaseProblem:
    """``constraints`` discretised on a given ``grid`` (step 2: new rows on the grid of step 1,
    so that marks, learner states and trajectories keep their meaning)."""
    mvc = constraints.mvc(grid.s)
    actions = constraints.action_table(grid)
    feasible = grid.sd[None, :] <= mvc[:, None] * (1 + 1e-12)
    feasible[-1, 1:] = False                   # only (N−1, 0) in the last column
    feasible[0, 0] = feasible[-1, 0] = True
    marked = np.zeros(grid.shape, bool) if marked is None else np.asarray(marked, bool)
    problem = PhaseProblem(grid, actions, feasible & ~marked, marked, constraints, boundary)
    # The Q table is ragged: one float per in-range action.
    check_grid_fits(*grid.shape, 8 * problem.action_count, what="its state tables and Q table")
    return problem
