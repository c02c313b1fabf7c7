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

from . import propagate
from .effects.base import Context
from .linear import H_STEP, Layout, LinearSystem, affine_maps, initial_state
from .model import Model
from .parameters import ParameterSet
from .rigid_body import STATE_NAMES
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
    """Sample-time conditions, shaped ``(1, N, 1)``."""
    return Context(data.vehicle, data.V[None, :, None], data.qbar[None, :, None],
                   data.p[None, :, None])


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
    return _predict_linear(model, pset, data, theta, jacobian)[0]


def delayed_states(model, system, vals, M, rho, z, S, other, Q):
    """Per channel, the state history its output reads: delayed or not.

    A delayed group reads ``expm(-M tau) Z[k]``, the state ``tau`` earlier,
    with ``M`` of the interval before the sample (held before the first).
    """
    zc = [z] * 4
    Sc = [S] * 4
    prev = np.concatenate(([0], np.arange(M.shape[0])))
    for grp in GROUPS:
        eff = model.delay(grp)
        if eff is None:
            continue
        tau = eff.delay(vals)
        tau0 = float(np.real(np.ravel(tau)[0]))
        Fd = -M[prev] * tau0
        sd = propagate.substeps(rho[prev] * tau0)
        if S is not None:
            dtau = np.ravel(np.imag(tau))[1:] / H_STEP if np.ndim(tau) else np.zeros(Q)

            def dFd(b, idx, tau0=tau0, dtau=dtau):
                rows = prev if idx is None else prev[idx]
                Mb = (M[rows] @ b[:, :, None])[:, :, 0]
                return -(tau0 * system.dM_times(b, rows) + Mb[:, :, None] * dtau[None, None, :])

            zd, Sd = propagate.expm_action(Fd, dFd, z, S, other, sd)
        else:
            zd, _ = propagate.expm_action(Fd, None, z, np.zeros(z.shape + (0,)), other[:0], sd)
            Sd = None
        for c in GROUPS[grp]:
            zc[c], Sc[c] = zd, Sd
    return zc, Sc


def _predict_linear(model, pset, data, theta, jacobian, x_ref=None):
    """The exact propagation; with ``x_ref`` (N, 4) the model is linearised about it.

    Returns the prediction and the augmented state history ``z`` (N, nz).
    """
    names = pset.free_names
    P = len(names)
    other = np.array([i for i, n in enumerate(names) if n not in STATE_NAMES], dtype=int)
    layout = Layout.of(model)
    ctx_s = contexts(data)
    h = np.diff(data.t)

    cols = other if jacobian else np.array([], dtype=int)
    Q = len(cols)
    vals = directional_values(pset, theta, cols)
    eps = 1e-3 * max(1.0, float(np.max(np.abs(x_ref)))) if x_ref is not None else 1.0
    sample = affine_maps(model, vals, ctx_s, None if x_ref is None else x_ref[None], eps)
    mid = tuple(0.5 * (m[:, :-1] + m[:, 1:]) for m in sample)   # interval mean, 2nd order
    system = LinearSystem(model, layout, vals, mid, sample, Q)

    # first sample, every free parameter as a direction (the state enters here)
    cols0 = np.arange(P) if jacobian else np.array([], dtype=int)
    vals0 = directional_values(pset, theta, cols0)
    ctx0 = Context(data.vehicle, data.V[:1, None, None], data.qbar[:1, None, None],
                   data.p[:1, None, None])
    maps0 = [m[:, 0] for m in affine_maps(model, vals0, ctx0,
                                          None if x_ref is None else x_ref[None, :1], eps)]
    Z0 = initial_state(model, layout, vals0, x0_of(vals0, 1 + len(cols0)), *maps0)

    M = system.M
    F = M * h[:, None, None]
    rho = spectral_bound(model, layout, vals, M)
    s = propagate.substeps(rho * h)
    Phi = propagate.expm_batch(F, s)
    z = propagate.recur(Phi, Z0[0].real)

    S = None
    if jacobian:
        S0 = (Z0[1:].imag / H_STEP).T                         # (nz, P)

        def dF(b, idx):
            return system.dM_times(b, idx) * (h if idx is None else h[idx])[:, None, None]

        _, gq = propagate.expm_action(F, dF, z[:-1], None, other, s)
        g = np.zeros(gq.shape[:2] + (P,))
        g[:, :, other] = gq
        S = propagate.recur_affine(Phi, g, S0)

    zc, Sc = delayed_states(model, system, vals, M, rho, z, S, other, Q)
    N = data.n
    y = np.empty((N, 4))
    jac = np.zeros((N, 4, P)) if jacobian else None
    C = system.C
    dCz = {}
    for c in range(4):
        y[:, c] = np.einsum("kj,kj->k", C[:, c, :], zc[c])
        if jacobian:
            jac[:, c, :] = np.einsum("kj,kjp->kp", C[:, c, :], Sc[c])
            key = id(zc[c])
            if key not in dCz:
                dCz[key] = system.dC_times(zc[c])
            jac[:, c, other] += dCz[key][:, c, :]
    return Prediction(y, jac, names, z), z
