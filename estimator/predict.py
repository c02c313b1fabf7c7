"""Model outputs and their exact sensitivities for one set of parameters.

The linear path (every effect linear) propagates the augmented system with
matrix exponentials, conditions held constant over each sample interval at
their interval-mean value; the nonlinear path (:mod:`estimator.nonlinear`)
integrates numerically.  Derivatives of the system matrices with respect to
the parameters are exact, by complex step through the model's own equations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import propagate
from .effects.base import Context
from .linear import Layout, affine_maps, assemble, initial_state
from .model import Model
from .parameters import ParameterSet
from .rigid_body import STATE_NAMES
from .vehicle import GROUPS, FlightData

H_STEP = 1e-20
"""Complex-step size: derivatives are exact to rounding for any small step."""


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
    """

    y: np.ndarray
    jac: np.ndarray | None
    names: tuple[str, ...]


def directional_values(pset: ParameterSet, theta: np.ndarray, cols, shape_tail=(1, 1)):
    """Parameter values with one complex-step direction per column in ``cols``.

    Returns a dict ``name -> value``; free values are arrays of shape
    ``(1 + len(cols),) + shape_tail``, direction 0 unperturbed.
    """
    D = 1 + len(cols)
    th = np.repeat(np.asarray(theta, dtype=complex)[:, None], D, axis=1)
    for d, c in enumerate(cols):
        th[c, d + 1] += 1j * H_STEP
    vals = pset.expand(th)
    return {k: (np.reshape(v, (D,) + shape_tail) if np.ndim(v) else v) for k, v in vals.items()}


def contexts(data: FlightData):
    """Sample-time and interval-mean conditions, shaped ``(1, N, 1)``."""
    def ctx(V, qbar, p):
        return Context(data.vehicle, V[None, :, None], qbar[None, :, None], p[None, :, None])

    def mid(a):
        return 0.5 * (a[:-1] + a[1:])

    return (ctx(data.V, data.qbar, data.p),
            ctx(mid(data.V), mid(data.qbar), mid(data.p)))


def spectral_bound(model: Model, layout: Layout, p, M: np.ndarray) -> np.ndarray:
    """Upper bound of the spectral radius of each ``M[k]`` (1/s)."""
    A = M[:, :4, :4]
    A2 = A @ A
    A4 = A2 @ A2
    rho = np.abs(A4).sum(axis=1).max(axis=1) ** 0.25
    for g in layout.dynamic_groups:
        wn, zeta = model.dynamics(g).natural(p)
        wn, zeta = float(np.real(np.ravel(wn)[0])), float(np.real(np.ravel(zeta)[0]))
        rho = np.maximum(rho, wn * (zeta + np.sqrt(max(zeta * zeta - 1.0, 0.0))))
    return rho


def x0_of(vals, D):
    return np.stack([np.broadcast_to(np.reshape(vals[n], (-1,)), (D,)) for n in STATE_NAMES], axis=1)


def predict(model: Model, pset: ParameterSet, data: FlightData, theta=None,
            jacobian: bool = True) -> Prediction:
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
    """
    theta = pset.vector() if theta is None else np.asarray(theta, dtype=float)
    if not model.linear:
        from .nonlinear import predict_nonlinear
        return predict_nonlinear(model, pset, data, theta, jacobian)
    return _predict_linear(model, pset, data, theta, jacobian)


def _predict_linear(model, pset, data, theta, jacobian):
    names = pset.free_names
    P = len(names)
    other = np.array([i for i, n in enumerate(names) if n not in STATE_NAMES], dtype=int)
    layout = Layout.of(model)
    ctx_s, ctx_m = contexts(data)
    h = np.diff(data.t)

    cols = other if jacobian else np.array([], dtype=int)
    vals = directional_values(pset, theta, cols)
    Mm, _ = assemble(model, layout, vals, *affine_maps(model, vals, ctx_m))
    _, C = assemble(model, layout, vals, *affine_maps(model, vals, ctx_s))

    # first sample, every free parameter as a direction (the state enters here)
    cols0 = np.arange(P) if jacobian else np.array([], dtype=int)
    vals0 = directional_values(pset, theta, cols0)
    ctx0 = Context(data.vehicle, data.V[:1, None, None], data.qbar[:1, None, None],
                   data.p[:1, None, None])
    maps0 = [m[:, 0] for m in affine_maps(model, vals0, ctx0)]
    Z0 = initial_state(model, layout, vals0, x0_of(vals0, 1 + len(cols0)), *maps0)

    M = Mm[0].real
    Cr = C[0].real
    F = M * h[:, None, None]
    rho = spectral_bound(model, layout, vals, M)
    s = propagate.substeps(rho * h)
    Phi = propagate.expm_batch(F, s)
    z = propagate.recur(Phi, Z0[0].real)

    S = None
    if jacobian:
        E = np.moveaxis(Mm[1:].imag / H_STEP, 0, 1)          # (N-1, Q, nz, nz)
        S0 = (Z0[1:].imag / H_STEP).T                         # (nz, P)
        _, g = propagate.expm_action(F, E * h[:, None, None, None], z[:-1],
                                     np.zeros(z[:-1].shape + (P,)), other, s)
        S = propagate.recur_affine(Phi, g, S0)

    # per-channel source of the state read by C: delayed or not
    zc = [z] * 4
    Sc = [S] * 4
    for g in GROUPS:
        eff = model.delay(g)
        if eff is None:
            continue
        tau = eff.delay(vals)
        tau0 = float(np.real(np.ravel(tau)[0]))
        prev = np.concatenate(([0], np.arange(len(h))))       # interval before each sample
        Fd = -M[prev] * tau0
        sd = propagate.substeps(rho[prev] * tau0)
        if jacobian:
            dtau = np.ravel(np.imag(tau))[1:] / H_STEP if np.ndim(tau) else np.zeros(len(other))
            dFd = -(E[prev] * tau0 + M[prev][:, None] * dtau[None, :, None, None])
            zd, Sd = propagate.expm_action(Fd, dFd, z, S, other, sd)
        else:
            zd, _ = propagate.expm_action(Fd, None, z, np.zeros(z.shape + (0,)), other[:0], sd)
            Sd = None
        for c in GROUPS[g]:
            zc[c], Sc[c] = zd, Sd

    N = data.n
    y = np.empty((N, 4))
    jac = np.zeros((N, 4, P)) if jacobian else None
    for c in range(4):
        y[:, c] = np.einsum("kj,kj->k", Cr[:, c, :], zc[c])
        if jacobian:
            jac[:, c, :] = np.einsum("kj,kjp->kp", Cr[:, c, :], Sc[c])
            dC = C[1:, :, c, :].imag / H_STEP                  # (Q, N, nz)
            jac[:, c, other] += np.einsum("qkj,kj->kq", dC, zc[c])
    return Prediction(y, jac, names)
