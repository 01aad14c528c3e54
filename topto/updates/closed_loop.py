r"""The closed loop the runs measured, fitted from them, to predict a plan's tracking transients.

A servo drives each joint with its own feedforward plus feedback on the tracking error
``e = q_ref − q`` (every plant returns the ``q`` it measured):

.. math::  \tau = F(s, \dot s, \ddot s) + K_p\,e + K_d\,\dot e
           = T(s, \dot s, \ddot s) - M(s)\,\ddot e

``F`` is the drive's feedforward and ``T`` the torque the path really takes on the reference
(both torque maps of the form of :class:`~topto.updates.torque_fit.TorqueMap`), ``M`` the arm's
inertia (coupled: a payload ties the wrists to the upper arm), ``K_p, K_d`` the drive's gains.
Every sample is linear in each side's unknowns, so both are Bayesian least squares over every
run. Between them they say how the error moves on *any* plan:
``M ë + K_d ė + K_p e = T − F``, a linear system driven by the map's mismatch, which
:meth:`ClosedLoop.transients` integrates along a candidate plan. The measured torque then is
``T − M ë``: the transient the planner keeps as margin, predicted for the plan itself instead
of the largest residual of earlier, different runs.

No part of it is a model of the arm given in advance: ``prior=nominal`` only starts ``T`` and
``F`` at the nominal model's torques. Where a fit is not physical (no tracking error measured,
gains or inertia not positive, the integration diverges) there is no closed loop and the update
keeps the measured residuals as margins.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from topto.core.jit import njit
from topto.core.trajectory import Trajectory
from topto.updates.torque_fit import CORRELATED_SAMPLES, KNOTS, Samples, TorqueMap, hat_basis

__all__ = ["ClosedLoop", "MASS_KNOTS", "SUBSTEPS", "tracking_error"]

#: Hat functions along s for each entry of the inertia M(s): the arm's inertia along a path
#: changes with its pose, slowly against the map's terms.
MASS_KNOTS = 2
#: Integration steps per control period for the error dynamics (a drive's loop runs faster
#: than its setpoints; at 1 ms and 25 Hz servos the error's step response is ~6 steps long).
SUBSTEPS = 4
#: Smallest tracking error, relative to the path's joint travel, that tells the gains apart
#: from noise [-]: below it the plant tracks (or reports) the reference exactly.
TRACKING_FLOOR = 1e-6
#: An integrated error over this is a diverging fit, not a prediction [rad].
DIVERGED = 0.5
#: Smallest eigenvalue of the active joints' inertia, × its largest [-].
MASS_FLOOR = 1e-3
#: Inertia scale below which a fitted largest eigenvalue (or a row's ``a``, in the tie) is taken
#: as none [kg·m²].
MASS_SCALE = 1e-9
#: A joint's gains count as measured where each is this many standard deviations of its fit [-].
CLEAR = 5.0
#: How closely the fitted inertia keeps ``M(s) q′(s)`` to the map's ``a(s)`` at each of
#: :data:`TIE_POINTS`, × each row's largest ``a`` [-] (cosine, 3 kg payload, two runs: 1% lets the
#: tie override what the transients say, an entry 71% off; 5% keeps both, 39%). Its weight does not
#: grow with the runs: the transients measured take over from it.
MASS_TIE = 0.05
#: Points along s where the tie to ``a(s)`` is held.
TIE_POINTS = 21


def tracking_error(samples: Samples, path) -> bool:
    """The runs measured a tracking error (over :data:`TRACKING_FLOOR` of a joint's travel):
    a plant that tracks (or reports) its reference exactly has no servo transients."""
    travel = np.maximum(np.ptp(path.q(np.linspace(0.0, 1.0, 201)), axis=0), 1e-3)
    return bool(np.max(np.abs(samples.error) / travel) >= TRACKING_FLOOR)


class ClosedLoop:
    """Fitted ``T``, ``F``, ``M(s)``, ``K_p``, ``K_d`` of a path (use :meth:`fit`).

    Only the joints whose feedback the runs measured clearly (:data:`CLEAR`) take part in the
    error dynamics: a joint that tracks within its sensor's noise is taken to track exactly (its
    gains cannot be told from the noise), and the transient the others' coupling puts on its
    torque is left to what the prediction misses on the runs.

    Attributes:
        need: The torque map ``T`` the reference takes (the planner's rows).
        feedforward: The torque map ``F`` the drive commands along the reference.
        active: The joints in the error dynamics, boolean ``(dof,)``.
        kp, kd: Their gains [N·m/rad], [N·m·s/rad] (every joint's; used where active).
    """

    def __init__(self, need: TorqueMap, feedforward: TorqueMap, mass_theta: np.ndarray, active, kp, kd,
                 mass_knots: int = MASS_KNOTS):
        self.need, self.feedforward = need, feedforward
        self.mass_theta = mass_theta                 # (dof, active, mass_knots): row j, active column k
        self.active = np.asarray(active, bool)
        self.kp, self.kd = np.asarray(kp, float), np.asarray(kd, float)
        self.mass_knots = mass_knots
        #: The map of ``T − F``, what drives the error (set by :meth:`fit`).
        self.drive: TorqueMap | None = None

    @classmethod
    def fit(cls, samples: Samples, path, torque_limit, nominal=None, knots: int = KNOTS,
            mass_knots: int = MASS_KNOTS) -> "ClosedLoop | None":
        """The closed loop from every sample, or None where the runs cannot tell it (no joint's
        feedback measured clearly, no positive inertia)."""
        limit = np.asarray(torque_limit, dtype=float)
        if not tracking_error(samples, path):
            return None
        err_scale = np.maximum(np.percentile(np.abs(samples.error), 99, axis=0), 1e-12)
        rate_scale = np.maximum(np.percentile(np.abs(samples.error_rate), 99, axis=0), 1e-12)

        def gains(j):
            columns = np.column_stack([samples.error[:, j], samples.error_rate[:, j]])
            # Weak: a stiff servo holds the limit at the largest error the runs measured, ×10.
            sizes = np.array([10 * limit[j] / err_scale[j], 10 * limit[j] / rate_scale[j]])
            return columns, sizes, []

        feedforward = TorqueMap(path, limit, nominal, knots).fit(samples, extra=gains)
        theta, std = np.array(feedforward.extra_theta), np.array(feedforward.extra_std)
        kp, kd = theta[:, 0], theta[:, 1]
        active = np.all(theta > CLEAR * std, axis=1)
        if not active.any():
            return None
        columns_of = np.flatnonzero(active)
        basis = hat_basis(samples.s, mass_knots)
        accel_scale = np.maximum(np.percentile(np.abs(samples.error_accel), 99, axis=0), 1e-6)

        def inertia(j):
            # τ_j = T_j − Σ_k M_jk(s) ë_k: the coefficients of −hat(s)·ë_k are M_jk at the knots.
            columns = np.hstack([-basis * samples.error_accel[:, k:k + 1] for k in columns_of])
            sizes = np.concatenate([np.full(mass_knots, 10 * limit[j] / accel_scale[k]) for k in columns_of])
            return columns, sizes, [(i * mass_knots, mass_knots) for i in range(columns_of.size)]

        need = TorqueMap(path, limit, nominal, knots).fit(samples, extra=inertia)
        mass = np.array(need.extra_theta).reshape(limit.size, columns_of.size, mass_knots)
        symmetric = _symmetric_mass(samples, need, path, active, mass_knots)
        if symmetric is None:
            return None
        mass[active] = symmetric
        m = np.einsum("kn,ijn->kij", basis, mass)        # every row j, active columns
        inertial = np.einsum("kja,ka->kj", m, samples.error_accel[:, active])
        # The map again, with the inertia held: fitted beside each row's own inertia, it matched
        # that one, not the symmetric M the transients are predicted with (what the loop then
        # missed on its own runs grew from 0.40 to 0.49 of the payload's wrist limit).
        need = TorqueMap(path, limit, nominal, knots).fit(dataclasses.replace(samples, tau=samples.tau + inertial))
        loop = cls(need, feedforward, mass, active, kp, kd, mass_knots)
        # The drive T − F fitted to what the error measured, M ë + K_d ė + K_p e, not as the
        # difference of two fits: each absorbs some of the other's step responses, and their
        # difference at a step of s̈ came out 7× too small (line, payload, run 1).
        drive = inertial + kp * samples.error + kd * samples.error_rate
        loop.drive = TorqueMap(path, limit, None, knots).fit(dataclasses.replace(samples, tau=drive))
        return None if loop.unphysical() else loop

    def unphysical(self) -> bool:
        """The fitted inertia has no positive eigenvalue somewhere along s (no arm)."""
        at = np.linspace(0.0, 1.0, 201)
        m = np.einsum("kn,ijn->kij", hat_basis(at, self.mass_knots), self.mass_theta[self.active])
        return bool(np.any(np.linalg.eigvalsh(0.5 * (m + np.transpose(m, (0, 2, 1))))[:, -1] <= 0.0))

    def mass(self, s) -> np.ndarray:
        """The active joints' inertia block at ``s``, ``(K, active, active)`` [kg·m²], symmetric
        and positive definite: an eigenvalue the runs left under :data:`MASS_FLOOR` of the largest
        (a direction they hardly excited) is raised to it, a fast mode that adds no transient of
        its own (the fit refuses an inertia with no positive eigenvalue)."""
        basis = hat_basis(np.atleast_1d(s), self.mass_knots)
        m = np.einsum("kn,ijn->kij", basis, self.mass_theta[self.active])
        values, vectors = np.linalg.eigh(0.5 * (m + np.transpose(m, (0, 2, 1))))
        values = np.maximum(values, MASS_FLOOR * np.maximum(values[:, -1:], MASS_SCALE))
        return np.einsum("kij,kj,klj->kil", vectors, values, vectors)

    def transients(self, trajectory: Trajectory, period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(t, s, r)`` at every control sample of ``trajectory``: the torque the loop is predicted
        to measure less the map ``T`` there, ``r = −M ë`` (K, dof) [N·m], 0 on the joints taken
        to track exactly; None if the prediction diverges."""
        count = int(np.ceil(trajectory.duration / period - 1e-9)) + 1
        h = period / SUBSTEPS
        fine = trajectory.at(np.arange(count * SUBSTEPS) * h)
        assert self.drive is not None
        drive = self.drive.predict(fine.s, fine.sd, fine.sdd, spread=False)[0][:, self.active]
        block = np.ascontiguousarray(self.mass(fine.s))
        kp, kd = self.kp[self.active], self.kd[self.active]
        try:
            step_inverse = np.linalg.inv(block + np.diag(h * kd + h * h * kp))
        except np.linalg.LinAlgError:
            return None
        # Only the active joints' own rows: a joint the runs hardly moved off its reference has
        # its coupling fitted from noise (its transient stays in what the prediction misses).
        r = np.zeros((fine.t.size, self.active.size))
        r[:, self.active] = _integrate(block, step_inverse, drive, kp, kd, h)
        if not np.all(np.isfinite(r)):
            return None
        return fine.t[::SUBSTEPS], fine.s[::SUBSTEPS], r[::SUBSTEPS]


def _symmetric_mass(samples: Samples, need: TorqueMap, path, active, mass_knots: int) -> np.ndarray | None:
    """The active joints' inertia ``M(s)`` fitted over all their rows at once, symmetric, and
    tied to the map's inertia term, ``(active, active, mass_knots)`` [kg·m²].

    Each row alone cannot tell its entries apart: every joint's error is driven by the same
    steps of s̈, so the columns ``ë_k`` move together (one run of the payload's cosine: the
    elbow's own inertia 0.79 against 1.32, its coupling to the shoulder 1.45 against 0.85, a
    cross term of 0.9 where the arm has none). Two facts of rigid arms pin them down:
    ``M = Mᵀ`` (half the unknowns, each seen from two rows) and ``a(s) = M(s) q′(s)``, the map's
    coefficient of s̈ (``q̈ = q′ s̈ + q″ ṡ²``), held to :data:`MASS_TIE` of each row's largest
    ``a``. With both, on that run, every entry comes within 42% of the plant's (73% without).
    The tie leaves out the share of ``a`` of the joints outside the loop (their ``M_jk q′_k``
    is not known): where that share is large the tie misleads (line under ``default``, the
    shoulder outside: 0.98 of an entry off with it, 0.80 without). None if the solve is not
    finite (samples that are not).
    """
    idx = np.flatnonzero(active)
    n = idx.size
    pairs = [(i, k) for i in range(n) for k in range(i, n)]
    slot = np.zeros((n, n), dtype=np.int64)
    for p, (i, k) in enumerate(pairs):
        slot[i, k] = slot[k, i] = p
    unknowns = len(pairs) * mass_knots

    def row_design(basis: np.ndarray, columns: np.ndarray, i: int) -> np.ndarray:
        # Row i's equation Σ_k M_ik(s) · columns_k on the symmetric unknowns.
        X = np.zeros((basis.shape[0], unknowns))
        for k in range(n):
            p = slot[i, k]
            X[:, p * mass_knots:(p + 1) * mass_knots] += basis * columns[:, k:k + 1]
        return X

    basis = hat_basis(samples.s, mass_knots)
    residual = samples.tau - need.predict(samples.s, samples.sd, samples.sdd, spread=False)[0]
    at = np.linspace(0.0, 1.0, TIE_POINTS)
    a, dq, tie_basis = need.terms(at)["a"], path.dq(at)[:, idx], hat_basis(at, mass_knots)
    gram, moment = np.zeros((unknowns, unknowns)), np.zeros(unknowns)
    largest = max(float(np.max(np.abs(a[:, idx]))), MASS_SCALE)
    # A weak prior: inertias as large as the largest the map's a(s) implies, ×10.
    size = 10.0 * largest
    for i, j in enumerate(idx):
        # τ_j − T_j = −Σ_k M_jk ë_k, weighted by the row's noise (counted as the map counts it).
        weight = 1.0 / (need.noise[j] ** 2 * CORRELATED_SAMPLES)
        X = row_design(basis, -samples.error_accel[:, idx], i)
        gram += weight * np.einsum("ki,kj->ij", X, X)
        moment += weight * np.einsum("ki,k->i", X, residual[:, j])
        X = row_design(tie_basis, dq, i)
        # Relative to the largest row's a: a row whose a is near zero does not override the data.
        weight = 1.0 / (MASS_TIE * max(float(np.max(np.abs(a[:, j]))), 0.01 * largest)) ** 2
        gram += weight * np.einsum("ki,kj->ij", X, X)
        moment += weight * np.einsum("ki,k->i", X, a[:, j])
    try:
        theta = np.linalg.solve(gram + np.eye(unknowns) / size ** 2, moment)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(theta)):
        return None
    out = np.zeros((n, n, mass_knots))
    for p, (i, k) in enumerate(pairs):
        out[i, k] = out[k, i] = theta[p * mass_knots:(p + 1) * mass_knots]
    return out


@njit(cache=True)
def _integrate(mass, step_inverse, drive, kp, kd, h):
    """Backward Euler of ``M ë + K_d ė + K_p e = drive`` from rest (stable however stiff the
    fitted inertia's smallest direction is; ``step_inverse = (M + h K_d + h² K_p)⁻¹`` per step);
    returns ``−M ë = −(drive − K_p e − K_d ė)`` at each step's start, inf from where |e| passes
    DIVERGED. Loops, not ``@``: a few joints, and no BLAS to compile."""
    n, active = drive.shape
    e = np.zeros(active)
    rate = np.zeros(active)
    rhs = np.zeros(active)
    out = np.empty((n, active))
    for i in range(n):
        for a in range(active):
            out[i, a] = -(drive[i, a] - kp[a] * e[a] - kd[a] * rate[a])
        # (M + h K_d + h² K_p) ė⁺ = M ė + h (drive − K_p e)
        for a in range(active):
            total = h * (drive[i, a] - kp[a] * e[a])
            for b in range(active):
                total += mass[i, a, b] * rate[b]
            rhs[a] = total
        worst = 0.0
        for a in range(active):
            total = 0.0
            for b in range(active):
                total += step_inverse[i, a, b] * rhs[b]
            rate[a] = total
        for a in range(active):
            e[a] += h * rate[a]
            worst = max(worst, abs(e[a]))
        if not worst <= DIVERGED:
            out[i:] = np.inf
            break
    return out
