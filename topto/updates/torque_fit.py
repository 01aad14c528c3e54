r"""The torque map of a path fitted to measured runs (DESIGN.md §2, "Beyond the paper").

Along a fixed path every joint's torque of a rigid arm with friction is

.. math::  \tau_j = a_j(s)\,\ddot s + b_j(s)\,\dot s^2 + v_j\,\dot q_j + f_j \tanh(\dot q_j / \epsilon) + c_j(s)

with ``q̇_j = q′_j(s) ṡ``: ``a`` the inertia the path sees (rotor included), ``b`` the
centripetal and Coriolis terms, ``v`` viscous and ``f`` Coulomb friction (with the shapes it
may take through a reversal of the joint, :data:`COULOMB_SHAPES`), ``c`` gravity and a
sensor's bias. ``a, b, c`` are smooth unknown functions of s, written on hat functions along s;
every control sample of every run is one linear equation in their coefficients.
:class:`TorqueMap` fits them by Bayesian least squares (a Gaussian prior on each term's size and
on its roughness along s), so the fit also says how uncertain it is where the runs have not
been. With a nominal model the fit learns the difference from its ``a, b, g`` (the model is
the prior mean).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from topto.core.path import Path
from topto.updates.base import Run

__all__ = ["TorqueMap", "Samples", "hat_basis", "KNOTS"]

#: Hat functions along s for each of a, b, c. Few, so that each term is averaged over ~1/11 of
#: the path: the servo's transients (10–30 ms, up to ~50% of a wrist limit at the start) then
#: stay in the residuals instead of being mistaken for a term (40 knots: hold torques 45–65% off).
KNOTS = 12
#: Joint speed over which Coulomb friction reaches its full value in the fit [rad/s].
COULOMB_SPEED = 0.05
#: The shapes friction may take through a reversal of a joint, each ``(lead [s], speed [rad/s])``:
#: ``tanh((q̇ + lead·q̈) / speed)`` less the full term. Through a reversal a gearbox's friction
#: (and MuJoCo's dry friction) is no function of q̇ alone: on pick-and-place the elbow's measured
#: torque turns over the ~15 ms before its reversal, which the sign of q̇ put at one instant, and
#: the fit missed 8% of the limit there in every run. Zero where the joint moves faster than
#: ~2 w (away from a reversal, and from the path's ends, where every joint starts and stops).
COULOMB_SHAPES = ((0.0, 0.3), (0.005, 0.05), (0.005, 0.3), (0.01, 0.05), (0.01, 0.3))
#: Prior size of each shape's coefficient, × the joint's limit [-].
SHAPE_SIZE = 0.1
#: Consecutive samples counted as one independent equation (the servo's transients are
#: correlated over ~10 ms at 1 ms): keeps the fit's uncertainty honest.
CORRELATED_SAMPLES = 10
#: Roughness prior: the second difference of a term between knots, × the term's size.
ROUGHNESS = 0.1


def coulomb_columns(qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """The Coulomb terms of one joint at its speeds ``qd`` [rad/s] and accelerations ``qdd``
    [rad/s²]: the full term, then each of :data:`COULOMB_SHAPES`, ``(K, 1 + len(COULOMB_SHAPES))``."""
    qd, qdd = np.asarray(qd, dtype=float)[:, None], np.asarray(qdd, float)[:, None]
    lead, speed = np.asarray(COULOMB_SHAPES, dtype=float).reshape(-1, 2).T
    full = np.tanh(qd / COULOMB_SPEED)
    return np.hstack([full, np.tanh((qd + qdd * lead) / speed) - full])


def hat_basis(s: np.ndarray, knots: int) -> np.ndarray:
    """Hat functions on ``knots`` uniform knots over [0, 1] at ``s``, shape ``(K, knots)``."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    u = np.minimum(s * (knots - 1), knots - 1 - 1e-12)
    i = np.floor(u).astype(np.int64)
    w = u - i
    basis = np.zeros((s.size, knots))
    rows = np.arange(s.size)
    basis[rows, i] = 1.0 - w
    basis[rows, i + 1] = w
    return basis


@dataclass(frozen=True, eq=False)
class Samples:
    """Every sample of the runs, on the reference: ``s, sd, sdd`` (K,), ``tau`` (K, dof), ``run`` (K,),
    and the tracking error ``e = q_ref − q`` the plant measured with its first and second time
    derivatives (finite differences), ``error, error_rate, error_accel`` (K, dof) [rad, rad/s, rad/s²]."""

    s: np.ndarray
    sd: np.ndarray
    sdd: np.ndarray
    tau: np.ndarray
    run: np.ndarray
    error: np.ndarray
    error_rate: np.ndarray
    error_accel: np.ndarray

    @classmethod
    def of(cls, runs: Sequence[Run]) -> "Samples":
        parts = []
        for i, run in enumerate(runs):
            m = run.measurement
            ref = run.trajectory.at(m.t)
            e = ref.q - m.q
            rate = np.gradient(e, m.t, axis=0) if m.t.size > 2 else np.zeros_like(e)
            accel = np.gradient(rate, m.t, axis=0) if m.t.size > 2 else np.zeros_like(e)
            parts.append((ref.s, ref.sd, ref.sdd, m.tau, np.full(m.t.size, i), e, rate, accel))
        return cls(*(np.concatenate([p[k] for p in parts]) for k in range(8)))


class TorqueMap:
    """The fitted torque map of a path: mean and standard deviation of every joint's torque.

    Args:
        path: The path.
        torque_limit: Per-joint limits [N·m] (the prior's scale).
        nominal: ``nominal(s) -> (a, b, g)`` of a model (the prior mean), or None.
        knots: Hat functions per term.
    """

    def __init__(self, path: Path, torque_limit, nominal=None, knots: int = KNOTS):
        self.path, self.limit, self.nominal, self.knots = path, np.asarray(torque_limit, float), nominal, knots

    # Features ---------------------------------------------------------------
    def _design(self, s, sd, sdd, j: int, dq=None, ddq=None) -> np.ndarray:
        basis = hat_basis(s, self.knots)
        if dq is None:
            dq = self.path.dq(s)
        if ddq is None:
            ddq = self.path.ddq(s)
        qd = dq[:, j] * sd
        # The shapes take the joint's acceleration less q′·s̈ (small where q′ turns over, at a
        # reversal), so that no row has s̈ inside a tanh.
        return np.hstack([basis * sdd[:, None], basis * (sd ** 2)[:, None], basis, qd[:, None],
                          coulomb_columns(qd, ddq[:, j] * sd ** 2)])

    def _prior_mean(self, s, sd, sdd) -> np.ndarray:
        if self.nominal is None:
            return np.zeros((np.size(s), self.limit.size))
        a, b, g = self.nominal(s)
        return a * sdd[:, None] + b * (sd ** 2)[:, None] + g

    def fit(self, samples: Samples, extra=None) -> "TorqueMap":
        """Fit every joint from ``samples``; returns self.

        Args:
            extra: ``extra(j) -> (columns (K, m), sizes (m,), smooth)`` more regressors of joint
                ``j``'s measured torque beside the map (the servo's feedback, the closed loop's
                inertia), with each coefficient's prior size and the ``(start, count)`` blocks of
                them that are knots along s (a roughness prior as the map's); their coefficients
                are kept in ``extra_theta`` (their standard deviations in ``extra_std``) and left out of
                :meth:`predict`.
        """
        k = self.knots
        y = samples.tau - self._prior_mean(samples.s, samples.sd, samples.sdd)
        dq, ddq = self.path.dq(samples.s), self.path.ddq(samples.s)
        # Each term's prior size: as large as the limit at the largest s̈, ṡ², q̇ the runs reached.
        sdd_ref = max(float(np.percentile(np.abs(samples.sdd), 90)), 1e-3)
        x_ref = max(float(np.percentile(samples.sd ** 2, 90)), 1e-3)
        self.theta, self.cov, self.noise, self.extra_theta, self.extra_std = [], [], [], [], []
        own = 3 * k + 2 + len(COULOMB_SHAPES)
        for j, limit in enumerate(self.limit):
            X = self._design(samples.s, samples.sd, samples.sdd, j, dq, ddq)
            qd_ref = max(float(np.max(np.abs(X[:, 3 * k]))), 1e-3)
            size = np.r_[np.full(k, limit / sdd_ref), np.full(k, limit / x_ref), np.full(k, limit),
                         limit / qd_ref, 0.2 * limit, np.full(len(COULOMB_SHAPES), SHAPE_SIZE * limit)]
            blocks = [(t * k, k) for t in range(3)]
            if extra is not None:
                columns, sizes, smooth = extra(j)
                X = np.hstack([X, columns])
                blocks += [(own + start, count) for start, count in smooth]
                size = np.r_[size, sizes]
            theta, cov, noise = _bayes_fit(X, y[:, j], size, blocks, limit)
            self.theta.append(theta[:own])
            self.cov.append(cov[:own, :own])
            self.noise.append(noise)
            self.extra_theta.append(theta[own:])
            self.extra_std.append(np.sqrt(np.diag(cov)[own:]))
        return self

    # What the fit says --------------------------------------------------------
    def predict(self, s, sd, sdd, spread: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the torques at states ``(s, ṡ, s̈)`` [N·m], each ``(K, dof)``
        (the deviation NaN with ``spread=False``: the mean alone is far cheaper)."""
        s, sd, sdd = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (s, sd, sdd))
        dq, ddq = self.path.dq(s), self.path.ddq(s)
        mean = self._prior_mean(s, sd, sdd)
        std = np.full_like(mean, np.nan)
        for j in range(self.limit.size):
            X = self._design(s, sd, sdd, j, dq, ddq)
            mean[:, j] += np.einsum("ki,i->k", X, self.theta[j])
            if spread:
                # Two operands at a time (a three-operand einsum loops over all of n·i·j at once, 10× slower).
                spread_j = np.einsum("ni,ni->n", np.einsum("ni,ij->nj", X, self.cov[j]), X)
                std[:, j] = np.sqrt(np.maximum(spread_j, 0.0))
        return mean, std

    def terms(self, s) -> dict[str, np.ndarray]:
        """The map's terms at ``s``, each ``(K, dof)`` [N·m per unit]: ``a`` (× s̈), ``b`` (× ṡ²),
        ``c`` (constant), ``viscous`` (per joint, × q̇) and ``coulomb`` (per joint, ``(dof, 1 +
        len(COULOMB_SHAPES))``: × each of :func:`coulomb_columns`)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        k, basis = self.knots, hat_basis(s, self.knots)
        theta = np.array(self.theta)                          # (dof, 3k + 2 + len(COULOMB_SHAPES))
        def on(part):
            return np.einsum("ki,ji->kj", basis, part)
        out = {"a": on(theta[:, :k]), "b": on(theta[:, k:2 * k]), "c": on(theta[:, 2 * k:3 * k]),
               "viscous": theta[:, 3 * k], "coulomb": theta[:, 3 * k + 1:]}
        if self.nominal is not None:
            a, b, g = self.nominal(s)
            out["a"], out["b"], out["c"] = out["a"] + a, out["b"] + b, out["c"] + g
        return out


def _bayes_fit(X: np.ndarray, y: np.ndarray, size: np.ndarray, blocks, limit: float):
    """Bayesian least squares of ``y ≈ X θ``: a Gaussian prior of ``size`` on each coefficient and
    on the second difference (× :data:`ROUGHNESS`) within each ``(start, count)`` block of knots,
    noise from the residuals (each counted over :data:`CORRELATED_SAMPLES`). Returns
    ``(θ, covariance, noise)``."""
    precision = np.diag(1.0 / size ** 2)
    for start, count in blocks:
        if count >= 3:
            second = np.diff(np.eye(count), 2, axis=0)
            block = slice(start, start + count)
            precision[block, block] += second.T @ second / (ROUGHNESS * size[start]) ** 2
    noise2 = (0.02 * limit) ** 2
    # einsum, not BLAS: the same sums in the same order whatever the arrays' alignment
    # (a BLAS kernel chosen by alignment moved T in the 10th digit between two seeded runs).
    gram, moment = np.einsum("ki,kj->ij", X, X), np.einsum("ki,k->i", X, y)
    for _ in range(3):        # the noise level from the residuals, then the fit again
        weight = 1.0 / (noise2 * CORRELATED_SAMPLES)
        cov = np.linalg.inv(gram * weight + precision)
        theta = np.einsum("ij,j->i", cov, moment) * weight
        noise2 = max(float(np.mean((y - np.einsum("ki,i->k", X, theta)) ** 2)), (1e-3 * limit) ** 2)
    return theta, 0.5 * (cov + cov.T), float(np.sqrt(noise2))
