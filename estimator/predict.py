"""Model outputs and their exact sensitivities for one set of parameters.

The linear path (every effect linear) propagates the augmented system with
matrix exponentials, the system held constant over each sample interval at
the mean of its values at the interval's two ends (second-order accurate in
the variation of the flight conditions); the nonlinear path (:mod:`estimator.nonlinear`)
integrates numerically.  Derivatives of the system matrices with respect to
the parameters are exact, by complex step through the model's own equations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import lti, propagate
from .effects.base import Context
from .linear import (H_STEP, Layout, LinearSystem, affine_maps, directional_values, initial_sensitivity,
                     initial_state, parameter_columns, sample_context, spectral_bound, x0_of)
from .model import Model
from .parameters import ParameterSet
from .vehicle import GROUPS, FlightData

@dataclass(frozen=True)
class Prediction:
    """Model outputs on the data's time grid.

    Attributes
    ----------
    y : ndarray, shape (N, 4)
        Predicted ``q, r, ay, az``.
    jac : ndarray, shape (N, 4, P) or None
        ``d y / d theta`` for the free parameters ``names``.
    names : tuple of str
    states : ndarray, shape (N, nz), optional
        Augmented state history: ``v, w, q, r``, instrument states, 1.
    """

    y: np.ndarray
    jac: np.ndarray | None
    names: tuple[str, ...]
    states: np.ndarray | None = None






def predict(model: Model, pset: ParameterSet, data: FlightData, theta=None,
            jacobian: bool = True, guess: np.ndarray | None = None) -> Prediction:
    """Outputs (and sensitivities) of ``model`` with free values ``theta``.

    Parameters
    ----------
    model : Model
    pset : ParameterSet
        Fixed values, ties and which parameters are free.
    data : FlightData
        Time grid and flight conditions (the measurements are not used).
    theta : ndarray, optional
        Free parameter vector (defaults to the values in ``pset``).
    jacobian : bool
        Compute ``d y / d theta`` too.
    guess : ndarray (N, nz), optional
        A nearby state history (``Prediction.states``) to start the
        nonlinear path's iterations from; ignored by linear models.
    """
    theta = pset.vector() if theta is None else np.asarray(theta, dtype=float)
    if not model.linear:
        from .nonlinear import predict_nonlinear
        return predict_nonlinear(model, pset, data, theta, jacobian, guess)
    if lti.applies(model, data):
        y, jac, z = lti.predict_constant(model, pset, data, theta, jacobian)
        return Prediction(y, jac, pset.free_names, z)
    return _predict_linear(model, pset, data, theta, jacobian)[0]


def delayed_states(model, system, vals, M, rho, z, S, other, Q, t):
    """Per channel, the state history its output reads: delayed or not.

    A delayed group reads ``expm(-M tau) Z[k]``, the state ``tau`` earlier,
    with ``M`` of the instant ``t - tau/2`` (interpolated between the
    intervals' centres, held beyond them, the first sample's own system
    before it), and the exact derivative of that.
    """
    zc = [z] * 4
    Sc = [S] * 4
    centres = 0.5 * (t[:-1] + t[1:])
    extrapolated = M.shape[0] > 1
    if extrapolated:   # the first sample's own system (extrapolated), for times before it
        centres = np.concatenate((t[:1], centres))
        M = np.concatenate((M[:1] - 0.5 * (M[1:2] - M[:1]), M))
        rho = np.concatenate((rho[:1], rho))

    def tangent(c, b):
        """``dM/dtheta @ b`` of the system at centre ``c`` (interval ``c - 1``)."""
        if not extrapolated:
            return system.dM_times(b, np.zeros_like(c))
        out = system.dM_times(b, np.maximum(c - 1, 0))
        first = c == 0
        if first.any():
            zero = np.zeros(int(first.sum()), dtype=int)
            out[first] = 1.5 * out[first] - 0.5 * system.dM_times(b[first], zero + 1)
        return out

    for grp in GROUPS:
        eff = model.delay(grp)
        if eff is None:
            continue
        tau = eff.delay(vals)
        tau0 = float(np.real(np.ravel(tau)[0]))
        # the system of the instant halfway back, interpolated between interval centres
        tq = np.clip(t - 0.5 * tau0, centres[0], centres[-1])
        j = np.clip(np.searchsorted(centres, tq, side="right") - 1, 0, max(len(centres) - 2, 0))
        if len(centres) > 1:
            width = (centres[j + 1] - centres[j])[:, None, None]
            frac = (tq[:, None, None] - centres[j][:, None, None]) / width
            Mq = M[j] + frac * (M[j + 1] - M[j])
            inside = ((t - 0.5 * tau0 > centres[0]) & (t - 0.5 * tau0 < centres[-1]))[:, None, None]
            dMq_dtau = np.where(inside, -0.5 * (M[j + 1] - M[j]) / width, 0.0)
            prev = np.where(frac[:, 0, 0] < 0.5, j, j + 1)
        else:
            Mq, prev, dMq_dtau = M[j], j, np.zeros_like(M[j])
            frac = np.zeros((len(t), 1, 1))
        Fd = -Mq * tau0
        sd = propagate.substeps(rho[prev] * tau0)
        if S is not None:
            dtau = np.ravel(np.imag(tau))[1:] / H_STEP if np.ndim(tau) else np.zeros(Q)

            Mtau = Mq + tau0 * dMq_dtau          # d(Mq tau)/d tau

            def dFd(b, idx, tau0=tau0, dtau=dtau, j=j, frac=frac, Mtau=Mtau):
                jj = j if idx is None else j[idx]
                f = (frac if idx is None else frac[idx])[:, :, 0, None]
                dMb = (1.0 - f) * tangent(jj, b) + f * tangent(jj + 1, b)
                Mb = ((Mtau if idx is None else Mtau[idx]) @ b[:, :, None])[:, :, 0]
                return -(tau0 * dMb + Mb[:, :, None] * dtau[None, None, :])

            zd, Sd = propagate.expm_action(Fd, dFd, z, S, other, sd)
        else:
            zd, _ = propagate.expm_action(Fd, None, z, np.zeros(z.shape + (0,)), other[:0], sd)
            Sd = None
        for c in GROUPS[grp]:
            zc[c], Sc[c] = zd, Sd
    return zc, Sc


def output_map(model, system, vals, t, c, names):
    """Output row of channel ``c`` per sample, and its derivative with respect to delay.

    A delayed channel without instrument dynamics reads ``H x + h`` of the
    instant ``t - tau`` (the map carries ``qbar`` and ``V``), interpolated
    linearly between samples; other rows are the sample rows of ``C``.

    Returns
    -------
    C : ndarray (N, nz)
    dC_dtau : ndarray (N, nz) or None
    tau_col : int or None
        Column of the free delay parameter in ``names``.
    blend : tuple or None
        ``(j, frac)``: the row is ``(1 - frac) C[j] + frac C[j + 1]``.
    """
    C = system.C[:, c, :]
    eff = next((model.delay(g) for g, ch in GROUPS.items() if c in ch), None)
    if eff is None or c in system.layout.slots:
        return C, None, None, None
    tau = float(np.real(np.ravel(eff.delay(vals))[0]))
    tq = np.clip(t - tau, t[0], t[-1])
    j = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    h = t[j + 1] - t[j]
    frac = ((tq - t[j]) / h)[:, None]
    slope = (C[j + 1] - C[j]) / h[:, None]
    Cd = C[j] + frac * (C[j + 1] - C[j])
    inside = (t - tau >= t[0])[:, None]
    tau_col = names.index(eff.tau) if eff.tau in names else None
    return Cd, np.where(inside, -slope, 0.0), tau_col, (j, frac)


KNOT_CHANGE = 2e-3
"""Relative change of the system matrix between the knots of the sensitivity forcing."""


def sensitivity_forcing(system, F, h, z, other, s) -> np.ndarray:
    """``g[k] = L(F[k], dF[k]) z[k]``, the parameters' forcing of the sensitivities.

    The Frechet derivatives are formed as matrices at knots, wherever a row
    of the interval's ``F = M h`` has changed by ``KNOT_CHANGE`` since the last knot
    (once for constant conditions and sampling), and interpolated linearly
    between knots: a relative error near ``KNOT_CHANGE**2`` for one small
    matrix product per sample.  When the knots would cost more than the
    per-sample Taylor series of the exact action (jittery sampling, few
    sub-steps), that is summed instead.

    Returns
    -------
    ndarray (N-1, nz, Q)
    """
    K, nz, _ = F.shape
    Q = len(other)
    # the largest relative change of any row of F (each row on its own scale)
    rows = np.maximum(np.linalg.norm(F[:-1], axis=2), 1e-300)
    step = np.max(np.linalg.norm(np.diff(F, axis=0), axis=2) / rows, axis=1)
    walk = np.concatenate(([0.0], np.cumsum(step)))
    knots = np.unique(np.concatenate(([0], np.searchsorted(walk, np.arange(0.0, walk[-1], KNOT_CHANGE)),
                                      [K - 1])))
    # a knot costs about nz times a sample's Taylor pass, but sub-steps multiply only the latter
    terms = 14
    smax = int(s.max()) if s.size else 0
    if Q == 0 or K < 8 or knots.size * nz * (terms + smax) > K * terms * 2 ** smax:
        def dF(b, idx):
            return system.dM_times(b, idx) * (h if idx is None else h[idx])[:, None, None]
        return propagate.expm_action(F, dF, z[:-1], None, other, s)[1]
    eye = np.eye(nz)
    E = system.dM_times(np.tile(eye, (knots.size, 1)), np.repeat(knots, nz))   # (knots*nz, nz, Q)
    E = E.reshape(knots.size, nz, nz, Q).transpose(0, 3, 2, 1) * h[knots, None, None, None]
    if knots.size > 1 and np.max(np.abs(F[knots] - F[knots[0]])) <= 1e-12 * np.max(np.abs(F[knots[0]])):
        _, L1 = propagate.frechet_batch(F[knots[:1]], E[:1], s[knots[:1]])    # constant: once
        L = np.broadcast_to(L1, (knots.size,) + L1.shape[1:])
    else:
        _, L = propagate.frechet_batch(F[knots], E, s[knots])                  # (knots, Q, nz, nz)
    # hat-function interpolation: each knot's matrix applied to the samples around it
    zk = z[:-1]
    out = np.zeros((K, Q * nz))
    Lm = L.reshape(knots.size, Q * nz, nz)                  # rows (q, i)
    edges = np.concatenate(([knots[0]], knots, [knots[-1]]))
    for i, kn in enumerate(knots):
        lo, hi = edges[i], edges[i + 2]
        idx = np.arange(lo, hi + 1)
        if idx.size == 0:
            continue
        wgt = np.ones(idx.size)
        if kn > lo:
            left = idx < kn
            wgt[left] = (idx[left] - lo) / (kn - lo)
        if hi > kn:
            right = idx > kn
            wgt[right] = (hi - idx[right]) / (hi - kn)
        if i == 0:
            wgt[idx < kn] = 1.0
        if i == knots.size - 1:
            wgt[idx > kn] = 1.0
        keep = wgt > 0
        idx, wgt = idx[keep], wgt[keep]
        out[idx] += wgt[:, None] * (zk[idx] @ Lm[i].T)
    return out.reshape(K, Q, nz).transpose(0, 2, 1)


def _predict_linear(model, pset, data, theta, jacobian, x_ref=None):
    """The exact propagation; with ``x_ref`` (N, 4) the model is linearised about it.

    Returns the prediction and the augmented state history ``z`` (N, nz).
    """
    names = pset.free_names
    P = len(names)
    other = parameter_columns(names)
    layout = Layout.of(model)
    ctx_s = sample_context(data)
    h = np.diff(data.t)

    cols = other if jacobian else np.array([], dtype=int)
    Q = len(cols)
    vals = directional_values(pset, theta, cols)
    eps = 1e-3 * max(1.0, float(np.max(np.abs(x_ref)))) if x_ref is not None else 1.0
    constant = x_ref is None and lti.constant_conditions(data)
    if constant:   # the same system at every sample: build it once
        ctx1 = Context(data.vehicle, data.V[:1, None, None], data.qbar[:1, None, None],
                       data.p[:1, None, None])
        sample = tuple(np.broadcast_to(m, m.shape[:1] + (data.n,) + m.shape[2:])
                       for m in affine_maps(model, vals, ctx1))
    else:
        sample = affine_maps(model, vals, ctx_s, None if x_ref is None else x_ref[None], eps)
    mid = tuple(0.5 * (m[:, :-1] + m[:, 1:]) for m in sample)   # interval mean, 2nd order
    system = LinearSystem(model, layout, vals, mid, sample, Q)

    # first sample: instruments in steady state; Z0 is affine in the state
    maps0 = [m[:, 0] for m in sample]
    Z0, G = initial_state(model, layout, vals, x0_of(vals, 1 + Q), *maps0)

    M = system.M
    F = M * h[:, None, None]
    rho = spectral_bound(model, layout, vals, M)
    s = propagate.substeps(rho * h)
    Phi = propagate.expm_batch(F, s)
    z = propagate.recur(Phi, Z0[0].real)

    S = None
    if jacobian:
        S0 = initial_sensitivity(Z0, G, names, other)
        gq = sensitivity_forcing(system, F, h, z, other, s)
        g = np.zeros(gq.shape[:2] + (P,))
        g[:, :, other] = gq
        S = propagate.recur_affine(Phi, g, S0)

    zc, Sc = delayed_states(model, system, vals, M, rho, z, S, other, Q, data.t)
    N = data.n
    y = np.empty((N, 4))
    jac = np.zeros((N, 4, P)) if jacobian else None
    dCz = {}
    for c in range(4):
        C, dC_dtau, tau_col, blend = output_map(model, system, vals, data.t, c, names)
        y[:, c] = np.einsum("kj,kj->k", C, zc[c])
        if jacobian:
            jac[:, c, :] = np.einsum("kj,kjp->kp", C, Sc[c])
            if blend is None:
                key = id(zc[c])
                if key not in dCz:
                    dCz[key] = system.dC_times(zc[c])
                jac[:, c, other] += dCz[key][:, c, :]
            else:
                j, frac = blend
                jac[:, c, other] += ((1.0 - frac) * system.dC_times(zc[c], j)[:, c, :]
                                     + frac * system.dC_times(zc[c], j + 1)[:, c, :])
            if tau_col is not None:
                jac[:, c, tau_col] += np.einsum("kj,kj->k", dC_dtau, zc[c])
    return Prediction(y, jac, names, z), z
