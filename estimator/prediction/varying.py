"""The exact propagation of a linear model in varying conditions.

The augmented system is held constant over each sample interval at the mean of
its values at the interval's two ends (second-order accurate in the variation of
the flight conditions), and each interval's step is the matrix exponential.
Derivatives of the system matrices with respect to the parameters are exact, by
complex step through the model's own equations, and the sensitivities' forcing
comes from Frechet derivatives of the exponential formed at knots.
"""

from __future__ import annotations

import numpy as np

from ..data import GROUPS, FlightData
from ..model.effects.base import Context
from ..model.model import Model
from ..model.parameters import ParameterSet
from . import exponentials
from .delays import delayed_states, output_map
from .outputs import Prediction
from .reuse import Propagation, Reuse
from .system import (Layout, LinearSystem, affine_maps, directional_values, first_context,
                     initial_sensitivity, initial_state, parameter_columns, sample_context, spectral_bound,
                     split_maps, value_direction, x0_of)

KNOT_CHANGE = 2e-3
"""Relative change of the system matrix between the knots of the sensitivity forcing."""


FEW_SAMPLES = 32
"""Up to this many samples the tangents are evaluated at every sample (one evaluation of
the maps, cheaper than a second one at the knots)."""


def knot_intervals(F: np.ndarray, change: float = KNOT_CHANGE) -> np.ndarray:
    """The intervals where a row of ``F`` has changed by ``change`` since the
    last such interval (each row on its own scale), the first and the last included."""
    return knots_of(row_change(F), change)


def row_change(F: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
    """The largest relative change of a row of ``F`` (K, ..., rows, cols) from each interval
    to the next, each row on its own scale: shape (K - 1,).  With ``v`` (K, ..., rows) the
    rows are those of ``[F v]``; either may be ``None`` (zero)."""
    num = den = 0.0
    for a in (F, None if v is None else v[..., None]):
        if a is not None:
            d = np.diff(a, axis=0)
            num = num + np.einsum("k...j,k...j->k...", d, d)
            den = den + np.einsum("k...j,k...j->k...", a[:-1], a[:-1])    # squared row norms
    ratio = np.asarray(num / np.maximum(den, 1e-300))
    return np.sqrt(ratio.reshape(ratio.shape[0], ratio[:1].size).max(axis=1, initial=0.0))


def knots_of(step: np.ndarray, change: float = KNOT_CHANGE) -> np.ndarray:
    """The intervals where the walk of the relative changes ``step`` (K - 1,) passes a
    multiple of ``change``, the first and the last included (linear in K, however dense)."""
    walk = np.concatenate(([0.0], np.cumsum(np.minimum(step, 1e6))))   # a row leaving zero: capped
    if not np.isfinite(walk[-1]):                                      # not a number: every interval
        return np.arange(step.size + 1)
    passed = np.floor(walk / change)
    return np.unique(np.concatenate(([0], 1 + np.flatnonzero(np.diff(passed) > 0), [step.size])))


def forcing_knots(mid, h, channels) -> np.ndarray:
    """The knots of the sensitivity forcing when the tangents are known at every interval.

    The forcing ``L(F, dF) z`` changes where ``F`` does and where the tangents
    ``dF`` do.  About a trajectory (the nonlinear path) the tangents of a
    nonlinear term follow the motion even where ``F`` barely changes (a cubic
    stiffness near zero): knots on ``F`` alone would interpolate them between
    distant knots.  The knots are therefore where a row of ``F``'s maps
    ``[A b] h`` and ``[H_c h_c] h`` (the channels with dynamics) or of any of
    their tangents has changed by ``KNOT_CHANGE``, each row on its own scale
    (bounded above by the change of the row and that of ``h``).

    Parameters
    ----------
    mid : tuple
        The interval means ``((A, dA), (b, db), (H, dH), (h, dh))`` (tangents
        ``(K, Q, ...)`` or ``None``).
    h : ndarray (K,)
        The intervals.
    channels : sequence of int
        The channels with dynamics (their instrument inputs enter ``F``).
    """
    (A, dA), (b, db), (H, dH), (hh, dh) = mid
    pairs = [(A, b), (dA, db)]
    if len(channels):
        c = np.asarray(channels)
        pairs += [(H[:, c], hh[:, c]), (None if dH is None else dH[:, :, c], None if dh is None else dh[:, :, c])]
    steps = [row_change(M, v) for M, v in pairs if M is not None or v is not None]
    # rows of ``X h``: at most (change of X) h'/h + |h' - h|/h
    ratio = h[1:] / h[:-1]
    return knots_of(np.max(steps, axis=0) * ratio + np.abs(ratio - 1.0))


def _mean(pair):
    """Interval means of a sample-wise ``(value, tangent)`` pair (second order)."""
    v, d = pair
    return 0.5 * (v[:-1] + v[1:]), None if d is None else 0.5 * (d[:-1] + d[1:])


def _interpolated(d: np.ndarray, j: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Tangents known at some samples, linear between them: ``(1 - w) d[j] + w d[j + 1]``."""
    w = w.reshape(w.shape + (1,) * (d.ndim - 1))
    return d[j] * (1.0 - w) + d[j + 1] * w


def _maps(model, data, vals, Q, x_ref, h, value=None, knots=None, eps=None):
    """The system's maps: interval means and samples as ``(value, tangent)`` pairs,
    the first sample's complex-step maps, and the knots of the sensitivity forcing.
    ``value``: the maps' values at every sample, known already (split, no tangents);
    ``knots``: the knots, known already (a block of a longer flight, :func:`propagate_blocks`);
    ``eps``: the difference step about ``x_ref`` (default from ``x_ref``'s size).

    The values are exact at every sample.  Without a linearisation point the
    tangents (they enter the Jacobian only) are evaluated at the samples
    bounding the knot intervals and interpolated linearly between them,
    where the system changes by less than ``KNOT_CHANGE``: that saves the
    complex-step evaluation of every sample in every direction.  Where the
    tangents are evaluated at every sample (about ``x_ref``, few samples), the
    knots of the forcing follow the tangents too (:func:`forcing_knots`).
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
        mid = tuple(_mean(p) for p in sample)
        knots = forcing_knots(mid, h, sorted(Layout.of(model).slots)) if Q else None
        return mid, sample, [m[:, 0] for m in maps], knots

    if x_ref is None and Q == 0 and value is not None:   # the values are all there is
        return tuple(_mean(p) for p in value), value, [v[:1] for v, _ in value], None
    if x_ref is not None or Q == 0 or N <= FEW_SAMPLES:
        if eps is None:
            eps = difference_step(x_ref)
        mid, sample, maps0, own = every_sample(affine_maps(model, vals, ctx, None if x_ref is None else x_ref[None],
                                                           eps))
        return mid, sample, maps0, own if knots is None else knots
    if value is None:
        value = split_maps(affine_maps(model, value_direction(vals), ctx), 0)
    if knots is None:
        knots = map_knots(value, h)
        at = knot_samples(knots, N)
        if 2 * at.size > N:              # the conditions vary too fast: every sample
            return every_sample(affine_maps(model, vals, ctx))
    else:
        at = knot_samples(knots, N)
    ctx_at = Context(data.vehicle, data.V[None, at, None], data.qbar[None, at, None], data.p[None, at, None],
                     data.pdot[None, at, None])
    maps = affine_maps(model, vals, ctx_at)
    tangents = [d for _, d in split_maps(maps, Q)]
    i = np.arange(N)                     # sample i lies between at[j] and at[j + 1]
    j = np.clip(np.searchsorted(at, i, side="right") - 1, 0, at.size - 2)
    w = (i - at[j]) / (at[j + 1] - at[j])
    sample = tuple((v, None if d is None else _interpolated(d, j, w)) for (v, _), d in zip(value, tangents))
    return tuple(_mean(p) for p in sample), sample, [m[:, 0] for m in maps], knots


def difference_step(x_ref) -> float:
    """The central-difference step about the linearisation point ``x_ref`` (any step is
    exact for an affine model, which has none)."""
    return 1e-3 * max(1.0, float(np.max(np.abs(x_ref)))) if x_ref is not None else 1.0


def map_knots(value, h: np.ndarray) -> np.ndarray:
    """The knots of the sensitivity forcing: the intervals where a row of ``[A b; H h] h``
    (vehicle, instrument inputs, direct outputs) has changed by ``KNOT_CHANGE``
    (:func:`knot_intervals`), from the maps' values at every sample (split, no tangents)."""
    (A, _), (b, _), (H, _), (hh, _) = (_mean(p) for p in value)
    rows = np.concatenate((np.concatenate((A, b[:, :, None]), axis=2),
                           np.concatenate((H, hh[:, :, None]), axis=2)), axis=1)
    return knot_intervals(rows * h[:, None, None])


def knot_samples(knots: np.ndarray, n: int) -> np.ndarray:
    """The samples where the tangents are evaluated: those bounding the knot intervals,
    the first and the last."""
    return np.unique(np.concatenate(([0, n - 1], knots, knots + 1)))


def sensitivity_forcing(system, F, h, z, other, s, knots=None) -> np.ndarray:
    """``g[k] = L(F[k], dF[k]) z[k]``, the parameters' forcing of the sensitivities.

    The Frechet derivatives are formed as matrices at knots, wherever a row
    of the interval's ``F = M h`` has changed by ``KNOT_CHANGE`` since the last knot
    (once for constant conditions and sampling; ``knots`` given: those, which
    follow the tangents too, :func:`forcing_knots`), and interpolated linearly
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
    if Q == 0:                            # no parameter moves the system: no forcing
        return np.zeros((K, nz, 0))
    knots = knot_intervals(F) if knots is None else knots
    # a knot costs about nz times a sample's Taylor pass, but sub-steps multiply only the latter
    terms = 14
    smax = int(s.max()) if s.size else 0
    if K < 8 or knots.size * nz * (terms + smax) > K * terms * 2 ** smax:
        def dF(b, idx):
            return system.dM_times(b, idx) * (h if idx is None else h[idx])[:, None, None]
        return exponentials.expm_action(F, dF, z[:-1], None, other, s)[1]
    eye = np.eye(nz)
    E = system.dM_times(np.tile(eye, (knots.size, 1)), np.repeat(knots, nz))   # (knots*nz, nz, Q)
    E = E.reshape(knots.size, nz, nz, Q).transpose(0, 3, 2, 1) * h[knots, None, None, None]
    if knots.size > 1 and np.max(np.abs(F[knots] - F[knots[0]])) <= 1e-12 * np.max(np.abs(F[knots[0]])):
        _, L1 = exponentials.frechet_batch(F[knots[:1]], E[:1], s[knots[:1]])    # constant: once
        L = np.broadcast_to(L1, (knots.size,) + L1.shape[1:])
    else:
        _, L = exponentials.frechet_batch(F[knots], E, s[knots])                  # (knots, Q, nz, nz)
    return interpolated_action(L.reshape(knots.size, Q * nz, nz), knots, z[:-1]).reshape(
        K, Q, nz).transpose(0, 2, 1)


def interpolated_action(L: np.ndarray, knots: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``(1 - w) L[j] z[i] + w L[j + 1] z[i]`` for every interval ``i`` between knots ``j``
    and ``j + 1`` (``w`` its fraction of the way): shape ``(K, rows)``.

    Only the two knots that bracket an interval meet its state, so the work and the
    memory are those of two products per interval, whatever the number of knots.

    Parameters
    ----------
    L : ndarray (knots, rows, nz)
        The matrices at the knots.
    knots : ndarray of int
        Increasing interval indices, the first 0 and the last ``K - 1``.
    z : ndarray (K, nz)
        The state at the start of every interval.
    """
    if knots.size == 1:
        return z @ L[0].T
    out = np.empty((z.shape[0], L.shape[1]))
    for j in range(knots.size - 1):
        lo, hi = knots[j], knots[j + 1] if j < knots.size - 2 else z.shape[0]
        w = ((np.arange(lo, hi) - lo) / (knots[j + 1] - lo))[:, None]
        seg = z[lo:hi]
        out[lo:hi] = (1.0 - w) * (seg @ L[j].T) + w * (seg @ L[j + 1].T)
    return out


def propagate_linear(model: Model, pset: ParameterSet, data: FlightData, theta, jacobian: bool, *,
                     x_ref=None, start=None, reuse: Reuse | None = None) -> Prediction:
    """The exact propagation; with ``x_ref`` (N, 4) the model is linearised about it.

    ``start`` ``(z0, S0)``: the augmented state (nz,) at the first sample and its
    sensitivity (nz, P) (``None`` without the Jacobian), instead of the
    instruments' steady state at the initial state ``theta`` names (a
    continuation of an earlier propagation, :mod:`estimator.fitting.slide`).
    ``reuse``: a :class:`Reuse` (neither ``x_ref`` nor ``start``).

    Returns the prediction, with the augmented state history ``z`` (N, nz) as its ``states``
    and, with the Jacobian, their sensitivities.
    """
    lead = delay_lead(model, pset, theta, data)
    if data.n - 1 > 2 * block_length(lead):
        return propagate_blocks(model, pset, data, theta, jacobian, lead, x_ref=x_ref, start=start)
    return propagate_span(model, pset, data, theta, jacobian, x_ref=x_ref, start=start, reuse=reuse)


def propagate_span(model: Model, pset: ParameterSet, data: FlightData, theta, jacobian: bool, *,
                   x_ref=None, start=None, reuse: Reuse | None = None, value=None,
                   knots: np.ndarray | None = None, eps: float | None = None) -> Prediction:
    """:func:`propagate_linear` in one pass over all of ``data``, its per-interval work held
    at once.  ``value`` and ``knots`` (a block of a longer flight, :func:`propagate_blocks`):
    the maps' values at every sample and the knots of the sensitivity forcing, known already;
    ``eps``: the difference step about ``x_ref``, the whole flight's."""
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
    mid, sample, maps0, knots = _maps(model, data, vals, Q, x_ref, h, value if kept is None else kept.value,
                                        knots, eps)
    system = LinearSystem(model, layout, vals, mid, sample, Q)

    if start is None:   # first sample: instruments in steady state; Z0 is affine in the state
        Z0, G = initial_state(model, layout, vals, x0_of(vals, 1 + Q), *maps0)
        z0 = Z0[0].real
    else:
        z0 = np.asarray(start[0], dtype=float)

    M = system.M
    F = M * h[:, None, None]
    rho = spectral_bound(model, layout, vals, M) if kept is None else kept.rho
    s = exponentials.substeps(rho * h)
    if kept is None:
        Phi = exponentials.expm_batch(F, s)
        chunks = exponentials.chunks_for(Phi)
        z = exponentials.recur(Phi, z0, chunks)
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
        S = exponentials.recur_affine(Phi, g, S0, chunks)

    N = data.n
    if not model.delayed:                    # every channel reads Z[k]
        y = np.einsum("kcj,kj->kc", system.C, z)
        jac = None
        if jacobian:
            jac = system.C @ S
            jac[:, :, other] += system.dC_times(z)
        return Prediction(y, jac, names, z, S)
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
    return Prediction(y, jac, names, z, S)



BLOCK = 1024
"""Sample intervals of a block of :func:`propagate_blocks`: the per-interval work (the maps
and their tangents, the transitions, the sensitivities' forcing) is held for one block at a
time.  Up to twice as many go in one pass."""


def block_length(lead: int) -> int:
    """Intervals of a block: :data:`BLOCK`, or four times ``lead`` where that is more."""
    return max(BLOCK, 4 * lead)


def delay_lead(model: Model, pset: ParameterSet, theta, data: FlightData) -> int:
    """Samples a block starts ahead of the first one it keeps: enough to hold the model's
    longest delay (a delayed output reads the system and the output map of the instant
    ``t - tau``), none without delays."""
    if not model.delayed:
        return 0
    vals = directional_values(pset, theta, [])
    taus = [float(np.real(np.ravel(e.delay(vals))[0]))
            for e in (model.delay(g) for g in GROUPS) if e is not None]
    tau = max(taus + [0.0])
    if not tau > 0:
        return 0
    return int(min(np.ceil(tau / float(np.min(np.diff(data.t)))), data.n)) + 2


def block_spans(n: int, lead: int = 0, knots: np.ndarray | None = None) -> list[tuple[int, int, int]]:
    """The blocks of an ``n``-sample propagation as ``(a, w, e)``: a block keeps samples ``w``
    to ``e`` and computes from ``a = w - lead`` (the first from 0) to ``e + 1`` (the last to
    ``e``), so that its last interval is the next block's first.

    The blocks are about equal, at most :func:`block_length` intervals and a half; a
    boundary is put on the nearest of ``knots`` within a quarter block of its place (and
    at least a quarter block from its neighbours, so that every block is longer than
    ``lead``), so that the blocks interpolate the sensitivities' forcing between the same
    knots as one pass.
    """
    size = block_length(lead)
    m = max(1, -(-(n - 1) // size))
    w = [0]
    for i in range(1, m):
        place = round(i * (n - 1) / m)
        if knots is not None and knots.size:
            k = int(knots[np.argmin(np.abs(knots - place))])
            if abs(k - place) <= size // 4 and k - w[-1] >= size // 4 and n - 1 - k >= size // 4:
                place = k
        w.append(place)
    w.append(n - 1)
    return [(max(0, w[i] - lead), w[i], w[i + 1]) for i in range(m)]


def sample_values(model: Model, vals, data: FlightData):
    """The maps' values at every sample (split, no tangents), evaluated block by block."""
    edges = list(range(0, data.n - 1, BLOCK)) + [data.n]
    parts = [split_maps(affine_maps(model, vals, sample_context(data.samples(i, j))), 0)
             for i, j in zip(edges[:-1], edges[1:])]
    return tuple((np.concatenate([p[k][0] for p in parts]), None) for k in range(4))


def propagate_blocks(model: Model, pset: ParameterSet, data: FlightData, theta, jacobian: bool,
                     lead: int = 0, *, x_ref=None, start=None) -> Prediction:
    """:func:`propagate_linear` block by block (:func:`block_spans`): what is kept for the
    whole flight is the state history, its sensitivities and the outputs with their
    Jacobian, so that the memory grows as the samples times the parameters.

    Each block after the first starts from the state (and sensitivities) that the one
    before computed at its first sample; samples a block computes beyond those it keeps
    (the lead a delay reads back into, the interval after its end) are dropped.  The
    maps' values and the knots of the sensitivity forcing are found over the whole
    flight, a block's boundaries are put on knots where one is near and made knots
    where none is, so that the outputs and the Jacobian equal one pass over the whole
    flight with those knots, to rounding.  About a linearisation point ``x_ref`` (the
    nonlinear path), and where the conditions vary so fast that the tangents are evaluated
    at every sample, each block finds its knots itself, from its own system: the Jacobian
    then moves by about the knots' interpolation error (1e-3 of itself about ``x_ref``).
    A :class:`Reuse` is not kept for a flight in blocks: it would hold the per-interval
    work of the whole flight again.
    """
    names = pset.free_names
    P = len(names)
    N = data.n
    h = np.diff(data.t)
    value = knots = None
    if x_ref is None and not data.constant_conditions:
        value = sample_values(model, directional_values(pset, theta, []), data)
        knots = map_knots(value, h)
    spans = block_spans(N, lead, knots)
    if knots is not None:    # where a block starts and where it is kept from are knots
        knots = np.union1d(knots, [i for a, w, _ in spans[1:] for i in (a, w)])
        if not jacobian or 2 * knot_samples(knots, N).size > N:
            knots = None
    nz = Layout.of(model).nz
    y = np.empty((N, 4))
    z = np.empty((N, nz))
    jac = np.empty((N, 4, P)) if jacobian else None
    S = np.empty((N, nz, P)) if jacobian else None
    for a, w, e in spans:
        c = min(e + 1, N - 1)                  # the block's last sample
        first = start if a == 0 else (z[a].copy(), S[a].copy() if jacobian else None)
        mine = None
        if knots is not None:
            mine = np.union1d(knots[(knots >= a) & (knots < c)], [a, c - 1]) - a
        part = propagate_span(model, pset, data.samples(a, c + 1), theta, jacobian,
                              x_ref=None if x_ref is None else x_ref[a:c + 1], start=first,
                              value=None if value is None else tuple((v[a:c + 1], None) for v, _ in value),
                              knots=mine, eps=difference_step(x_ref))
        k, n = w - a, e + 1 - a
        y[w:e + 1] = part.y[k:n]
        z[w:e + 1] = part.states[k:n]
        if jacobian:
            jac[w:e + 1] = part.jac[k:n]
            S[w:e + 1] = part.sensitivities[k:n]
    return Prediction(y, jac, names, z, S)
