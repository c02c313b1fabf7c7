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
from .linear import (H_STEP, Layout, LinearSystem, affine_maps, directional_values, first_context,
                     initial_sensitivity, initial_state, parameter_columns, sample_context, spectral_bound,
                     split_maps, value_direction, x0_of)
from .model import Model
from .parameters import ParameterSet
from .reuse import Propagation, Reuse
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
    sensitivities : ndarray, shape (N, nz, P), optional
        ``d states / d theta`` (linear models, with the Jacobian).
    """

    y: np.ndarray
    jac: np.ndarray | None
    names: tuple[str, ...]
    states: np.ndarray | None = None
    sensitivities: np.ndarray | None = None


def predict(model: Model, pset: ParameterSet, data: FlightData, theta=None,
            jacobian: bool = True, guess: np.ndarray | None = None,
            reuse: Reuse | None = None) -> Prediction:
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
    reuse : Reuse, optional
        Keeps the propagation of a prediction without the Jacobian, and
        hands it to one with it at the same ``theta`` (linear models in
        varying conditions); the results are the same to rounding.
    """
    theta = pset.vector() if theta is None else np.asarray(theta, dtype=float)
    if not model.linear:
        from .nonlinear import predict_nonlinear
        return predict_nonlinear(model, pset, data, theta, jacobian, guess)
    if lti.applies(model, data):
        y, jac, z, S = lti.predict_constant(model, pset, data, theta, jacobian)
        return Prediction(y, jac, pset.free_names, z, S)
    return _predict_linear(model, pset, data, theta, jacobian, reuse=reuse)[0]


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


FEW_SAMPLES = 32
"""Up to this many samples the tangents are evaluated at every sample (one evaluation of
the maps, cheaper than a second one at the knots)."""


def knot_intervals(F: np.ndarray) -> np.ndarray:
    """The intervals where a row of ``F`` has changed by ``KNOT_CHANGE`` since the
    last such interval (each row on its own scale), the first and the last included."""
    K = F.shape[0]
    rows = np.maximum(np.linalg.norm(F[:-1], axis=2), 1e-300)
    step = np.max(np.linalg.norm(np.diff(F, axis=0), axis=2) / rows, axis=1, initial=0.0)
    walk = np.concatenate(([0.0], np.cumsum(step)))
    return np.unique(np.concatenate(([0], np.searchsorted(walk, np.arange(0.0, walk[-1], KNOT_CHANGE)),
                                     [K - 1])))


def _mean(pair):
    """Interval means of a sample-wise ``(value, tangent)`` pair (second order)."""
    v, d = pair
    return 0.5 * (v[:-1] + v[1:]), None if d is None else 0.5 * (d[:-1] + d[1:])


def _interpolated(d: np.ndarray, j: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Tangents known at some samples, linear between them: ``(1 - w) d[j] + w d[j + 1]``."""
    w = w.reshape(w.shape + (1,) * (d.ndim - 1))
    return d[j] * (1.0 - w) + d[j + 1] * w


def _maps(model, data, vals, Q, x_ref, h, value=None):
    """The system's maps: interval means and samples as ``(value, tangent)`` pairs,
    the first sample's complex-step maps, and the knots of the sensitivity forcing.
    ``value``: the maps' values at every sample, known already (split, no tangents).

    The values are exact at every sample.  Without a linearisation point the
    tangents (they enter the Jacobian only) are evaluated at the samples
    bounding the knot intervals and interpolated linearly between them,
    where the system changes by less than ``KNOT_CHANGE``: that saves the
    complex-step evaluation of every sample in every direction.
    """
    N = data.n
    if x_ref is None and data.constant_conditions:   # the same system at every sample: once
        maps = affine_maps(model, vals, first_context(data))
        one = split_maps(maps, Q)
        sample = tuple((np.broadcast_to(v, (N,) + v.shape[1:]),
                        None if d is None else np.broadcast_to(d, (N,) + d.shape[1:])) for v, d in one)
        mid = tuple((v[:-1], None if d is None else d[:-1]) for v, d in sample)
        return mid, sample, [m[:, 0] for m in maps], None
    ctx = sample_context(data)

    def every_sample(maps):
        sample = split_maps(maps, Q)
        return tuple(_mean(p) for p in sample), sample, [m[:, 0] for m in maps], None

    if x_ref is not None or Q == 0 or N <= FEW_SAMPLES:
        eps = 1e-3 * max(1.0, float(np.max(np.abs(x_ref)))) if x_ref is not None else 1.0
        return every_sample(affine_maps(model, vals, ctx, None if x_ref is None else x_ref[None], eps))
    if value is None:
        value = split_maps(affine_maps(model, value_direction(vals), ctx), 0)
    # knots where a row of [A b; H h] h (vehicle, instrument inputs, direct outputs) changes
    (A, _), (b, _), (H, _), (hh, _) = (_mean(p) for p in value)
    rows = np.concatenate((np.concatenate((A, b[:, :, None]), axis=2),
                           np.concatenate((H, hh[:, :, None]), axis=2)), axis=1)
    knots = knot_intervals(rows * h[:, None, None])
    at = np.unique(np.concatenate(([0, N - 1], knots, knots + 1)))
    if 2 * at.size > N:                  # the conditions vary too fast: every sample
        return every_sample(affine_maps(model, vals, ctx))
    ctx_at = Context(data.vehicle, data.V[None, at, None], data.qbar[None, at, None], data.p[None, at, None])
    maps = affine_maps(model, vals, ctx_at)
    tangents = [d for _, d in split_maps(maps, Q)]
    i = np.arange(N)                     # sample i lies between at[j] and at[j + 1]
    j = np.clip(np.searchsorted(at, i, side="right") - 1, 0, at.size - 2)
    w = (i - at[j]) / (at[j + 1] - at[j])
    sample = tuple((v, None if d is None else _interpolated(d, j, w)) for (v, _), d in zip(value, tangents))
    return tuple(_mean(p) for p in sample), sample, [m[:, 0] for m in maps], knots


def sensitivity_forcing(system, F, h, z, other, s, knots=None) -> np.ndarray:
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
    knots = knot_intervals(F) if knots is None else knots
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
    # linear interpolation between knots: each knot's matrices applied to every state, blended
    Lm = L.reshape(knots.size * Q * nz, nz)                 # rows (knot, q, i)
    Y = (z[:-1] @ Lm.T).reshape(K, knots.size, Q * nz)
    if knots.size == 1:
        out = Y[:, 0]
    else:
        i = np.arange(K)
        j = np.clip(np.searchsorted(knots, i, side="right") - 1, 0, knots.size - 2)
        w = ((i - knots[j]) / (knots[j + 1] - knots[j]))[:, None]
        out = (1.0 - w) * Y[i, j] + w * Y[i, j + 1]
    return out.reshape(K, Q, nz).transpose(0, 2, 1)


def _predict_linear(model, pset, data, theta, jacobian, x_ref=None, start=None, reuse=None):
    """The exact propagation; with ``x_ref`` (N, 4) the model is linearised about it.

    ``start`` ``(z0, S0)``: the augmented state (nz,) at the first sample and its
    sensitivity (nz, P) (``None`` without the Jacobian), instead of the
    instruments' steady state at the initial state ``theta`` names (a
    continuation of an earlier propagation, :mod:`estimator.slide`).
    ``reuse``: a :class:`Reuse` (neither ``x_ref`` nor ``start``).

    Returns the prediction and the augmented state history ``z`` (N, nz).
    """
    names = pset.free_names
    P = len(names)
    other = parameter_columns(names)
    layout = Layout.of(model)
    h = np.diff(data.t)

    cols = other if jacobian else np.array([], dtype=int)
    Q = len(cols)
    vals = directional_values(pset, theta, cols)
    # only the knots' path (varying conditions, many samples) takes the values apart from the tangents
    reusable = (reuse is not None and x_ref is None and start is None and not data.constant_conditions
                and data.n > FEW_SAMPLES)
    kept = reuse.matching(model, pset, data, theta) if reusable and jacobian else None
    mid, sample, maps0, knots = _maps(model, data, vals, Q, x_ref, h, None if kept is None else kept.value)
    system = LinearSystem(model, layout, vals, mid, sample, Q)

    if start is None:   # first sample: instruments in steady state; Z0 is affine in the state
        Z0, G = initial_state(model, layout, vals, x0_of(vals, 1 + Q), *maps0)
        z0 = Z0[0].real
    else:
        z0 = np.asarray(start[0], dtype=float)

    M = system.M
    F = M * h[:, None, None]
    rho = spectral_bound(model, layout, vals, M) if kept is None else kept.rho
    s = propagate.substeps(rho * h)
    if kept is None:
        Phi = propagate.expm_batch(F, s)
        chunks = propagate.chunks_for(Phi)
        z = propagate.recur(Phi, z0, chunks)
        if reusable and not jacobian:
            reuse.keep(Propagation(model, pset, data, np.array(theta, dtype=float), sample, rho, Phi, chunks, z))
    else:
        Phi, chunks, z = kept.Phi, kept.chunks, kept.z

    S = None
    if jacobian:
        S0 = initial_sensitivity(Z0, G, names, other) if start is None else start[1]
        gq = sensitivity_forcing(system, F, h, z, other, s, knots)
        g = np.zeros(gq.shape[:2] + (P,))
        g[:, :, other] = gq
        S = propagate.recur_affine(Phi, g, S0, chunks)

    N = data.n
    if not model.delayed:                    # every channel reads Z[k]
        y = np.einsum("kcj,kj->kc", system.C, z)
        jac = None
        if jacobian:
            jac = system.C @ S
            jac[:, :, other] += system.dC_times(z)
        return Prediction(y, jac, names, z, S), z
    zc, Sc = delayed_states(model, system, vals, M, rho, z, S, other, Q, data.t)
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
    return Prediction(y, jac, names, z, S), z
