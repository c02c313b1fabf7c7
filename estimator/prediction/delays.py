"""Pure time delays of an instrument group: the state history each channel reads.

A delayed group reads ``expm(-M tau) Z[k]``, the state ``tau`` earlier, with the system of
the instant ``t - tau/2``; a delayed channel without instrument dynamics reads its output
map at ``t - tau``, interpolated between samples.
"""

from __future__ import annotations

import numpy as np

from ..data import GROUPS
from . import exponentials
from .system import H_STEP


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

    def centred(c):
        """What :func:`tangent` reads of the system at centres ``c``, gathered once: the Taylor
        terms of one action apply it to a new ``b`` each, at the same centres."""
        if not extrapolated:
            return system.maps_at(np.zeros_like(c)), None, None
        first = c == 0
        second = system.maps_at(np.ones(int(first.sum()), dtype=int)) if first.any() else None
        return system.maps_at(np.maximum(c - 1, 0)), first, second

    def tangent(at, b):
        """``dM/dtheta @ b`` of the system at centre ``c`` (interval ``c - 1``), ``at`` its
        :func:`centred`."""
        maps, first, second = at
        out = system.dM_times(b, at=maps)
        if second is not None:
            out[first] = 1.5 * out[first] - 0.5 * system.dM_times(b[first], at=second)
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
        sd = exponentials.substeps(rho[prev] * tau0)
        if S is not None:
            dtau = np.ravel(np.imag(tau))[1:] / H_STEP if np.ndim(tau) else np.zeros(Q)

            Mtau = Mq + tau0 * dMq_dtau          # d(Mq tau)/d tau

            gathered: dict = {}

            def dFd(b, idx, tau0=tau0, dtau=dtau, j=j, frac=frac, Mtau=Mtau, gathered=gathered):
                key = None if idx is None else idx.tobytes()
                if key not in gathered:               # the same rows for every Taylor term
                    jj = j if idx is None else j[idx]
                    gathered.clear()
                    gathered[key] = (centred(jj), centred(jj + 1))
                below, above = gathered[key]
                f = (frac if idx is None else frac[idx])[:, :, 0, None]
                dMb = (1.0 - f) * tangent(below, b) + f * tangent(above, b)
                Mb = ((Mtau if idx is None else Mtau[idx]) @ b[:, :, None])[:, :, 0]
                return -(tau0 * dMb + Mb[:, :, None] * dtau[None, None, :])

            zd, Sd = exponentials.expm_action(Fd, dFd, z, S, other, sd)
        else:
            zd, _ = exponentials.expm_action(Fd, None, z, np.zeros(z.shape + (0,)), other[:0], sd)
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
