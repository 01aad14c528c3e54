"""The :class:`Path` interface: a geometric path q(s) in joint space."""

from __future__ import annotations

import abc

import numpy as np

__all__ = ["Path", "PathDerivatives"]


class PathDerivatives(tuple):
    """``(q, dq, ddq)``, each of shape ``(K, dof)``: q [rad], q' [rad], q'' [rad]."""

    __slots__ = ()

    def __new__(cls, q, dq, ddq):
        return super().__new__(cls, (q, dq, ddq))

    q = property(lambda self: self[0])
    dq = property(lambda self: self[1])
    ddq = property(lambda self: self[2])


class Path(abc.ABC):
    """A path in joint space parametrised by s ∈ [0, 1].

    Subclasses set ``dof`` and ``joint_names`` and implement :meth:`derivatives`.
    Derivatives are with respect to s: ``q' = dq/ds`` [rad], ``q'' = d²q/ds²`` [rad]
    (prismatic joints: [m]).
    """

    #: Number of joints.
    dof: int
    #: Joint names, in the order of the columns of q.
    joint_names: tuple[str, ...]
    #: Registry name of the path, for reports.
    name: str = "path"
    #: Phase grid ``(N, M)`` used when the user gives none (the paper's 350×500).
    default_grid: tuple[int, int] = (350, 500)

    @abc.abstractmethod
    def derivatives(self, s: np.ndarray) -> PathDerivatives:
        """q(s), q'(s), q''(s) at the parameters ``s`` (1-D, each in [0, 1])."""

    # Convenience accessors -------------------------------------------------
    def q(self, s) -> np.ndarray:
        """Joint positions at ``s``, shape ``(K, dof)`` [rad]."""
        return self.derivatives(_as_s(s))[0]

    def dq(self, s) -> np.ndarray:
        """First derivative q'(s), shape ``(K, dof)`` [rad]."""
        return self.derivatives(_as_s(s))[1]

    def ddq(self, s) -> np.ndarray:
        """Second derivative q''(s), shape ``(K, dof)`` [rad]."""
        return self.derivatives(_as_s(s))[2]

    def describe(self) -> dict:
        """JSON-ready description written to ``summary.json``."""
        return {"name": self.name, "dof": self.dof, "joint_names": list(self.joint_names)}


def _as_s(s) -> np.ndarray:
    s = np.atleast_1d(np.asarray(s, dtype=float))
    if s.ndim != 1:
        raise ValueError("s must be a scalar or a 1-D array")
    if np.any(s < -1e-12) or np.any(s > 1 + 1e-12):
        raise ValueError("s must lie in [0, 1]")
    return np.clip(s, 0.0, 1.0)


def check_s(s) -> np.ndarray:
    """Validate and clip an array of path parameters (for implementations)."""
    return _as_s(s)
