"""The augmented linear system of a model: vehicle + instruments + constant.

State layout ``Z = [v, w, q, r, (y1, y2) per channel with dynamics, 1]``,
where for an instrument channel ``y1 = z`` and ``y2 = z'/wn`` (scaled so
that every block of ``M`` is of the order of its natural frequency)::

    x'  = A x + b
    y1' = wn y2
    y2' = -wn y1 - 2 zeta wn y2 + wn (H_i x + h_i)

``A, b`` (vehicle) and ``H, h`` (the signals entering the instruments after
lever arm, misalignment and scale) are read off the model's own equations by
evaluating them at the zero state and the unit states, so an effect is only
ever written once, as physics.  Every function here works on complex inputs,
which is how the estimator differentiates (complex step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .effects.base import Context, Motion
from .model import Model
from .vehicle import GROUPS

_N_X = 4


@dataclass(frozen=True)
class Layout:
    """Where each instrument channel's two states sit in ``Z``."""

    dynamic_groups: tuple[str, ...]
    slots: dict  # channel index -> index of y1 (y2 follows)
    nz: int

    @classmethod
    def of(cls, model: Model) -> "Layout":
        groups = tuple(g for g in GROUPS if model.dynamics(g) is not None)
        slots, k = {}, _N_X
        for g in groups:
            for c in GROUPS[g]:
                slots[c] = k
                k += 2
        return cls(groups, slots, k + 1)


def _lead(v, shape):
    """Broadcast a parameter value (scalar or shaped ``(D, 1, 1)``) to ``shape``."""
    v = np.asarray(v)
    while v.ndim > len(shape):
        v = v[..., 0]
    return np.broadcast_to(v, shape)


def _stack(parts, shape) -> np.ndarray:
    return np.stack([np.broadcast_to(p, shape) for p in parts], axis=-2)


def affine_maps(model: Model, p, ctx: Context, x_ref=None, eps: float = 1.0):
    """Vehicle map ``x' = A x + b`` and instrument-input map ``u = H x + h``.

    Parameters
    ----------
    model : Model
    p : mapping
        Parameter values, arrays broadcasting to ``(D, N, 1)``.
    ctx : Context
        Conditions broadcasting to ``(1, N, 1)``.
    x_ref : ndarray, shape (D, 1, 4), optional
        Linearisation point (zero for a linear model).
    eps : float
        Step of the central difference (a linear model is exact with any).

    Returns
    -------
    A : (D, N, 4, 4), b : (D, N, 4), H : (D, N, 4, 4), h : (D, N, 4)
    """
    # columns: reference, then +eps and -eps along each state
    basis = np.zeros((1, 1, 2 * _N_X + 1, _N_X))
    for i in range(_N_X):
        basis[..., 1 + i, i] = eps
        basis[..., 1 + _N_X + i, i] = -eps
    X = basis if x_ref is None else x_ref[:, :, None, :] + basis
    x = Motion(X[..., 0], X[..., 1], X[..., 2], X[..., 3])
    u, xdot = model.sensor_inputs(x, p, ctx)
    shape = np.broadcast_shapes(*(np.shape(a) for a in (*u, xdot.v, xdot.w, xdot.q, xdot.r)),
                                X.shape[:-1])
    F = _stack((xdot.v, xdot.w, xdot.q, xdot.r), shape)   # (D, N, 4, 9)
    U = _stack(u, shape)
    out = []
    for G in (F, U):
        J = (G[..., 1:1 + _N_X] - G[..., 1 + _N_X:]) / (2.0 * eps)
        g0 = G[..., 0]
        if x_ref is not None:
            g0 = g0 - np.einsum("...ij,...j->...i", J, np.broadcast_to(x_ref, g0.shape[:-1] + (_N_X,)))
        out += [J, g0]
    return tuple(out)


def assemble(model: Model, layout: Layout, p, A, b, H, h):
    """System matrix ``M`` (D, N, nz, nz) and output map ``C`` (D, N, 4, nz).

    ``C`` reads the instrument state ``y1`` for channels with dynamics and
    ``H x + h`` for the others; the channel biases are in its last column.
    """
    shape = A.shape[:-2]
    dtype = np.result_type(A, H, *(np.asarray(v) for v in p.values()))
    nz = layout.nz
    M = np.zeros(shape + (nz, nz), dtype=dtype)
    M[..., :_N_X, :_N_X] = A
    M[..., :_N_X, -1] = b
    C = np.zeros(shape + (4, nz), dtype=dtype)
    for g in layout.dynamic_groups:
        wn, zeta = model.dynamics(g).natural(p)
        wn, zeta = _lead(wn, shape), _lead(zeta, shape)
        for c in GROUPS[g]:
            i = layout.slots[c]
            M[..., i, i + 1] = wn
            M[..., i + 1, i] = -wn
            M[..., i + 1, i + 1] = -2.0 * zeta * wn
            M[..., i + 1, :_N_X] = wn[..., None] * H[..., c, :]
            M[..., i + 1, -1] = wn * h[..., c]
            C[..., c, i] = 1.0
    for c in range(4):
        if c not in layout.slots:
            C[..., c, :_N_X] = H[..., c, :]
            C[..., c, -1] = h[..., c]
    for c, bias in enumerate(model.biases(p)):
        C[..., c, -1] = C[..., c, -1] + _lead(bias, shape)
    return M, C


def initial_state(model: Model, layout: Layout, p, x0, A, b, H, h):
    """Augmented state at the first sample, instruments in steady state.

    Notes
    -----
    physics.md (seed Eq. 9 and after): with ``L = 2 zeta wn``, ``W = wn^2``,
    ``P_i = W H_i (A^2 + L A + W I)^-1``, ``c_i = h_i - (P_i A b + L P_i b)/W``;
    then ``z = P_i x + c_i`` and ``z' = P_i (A x + b)``.

    Parameters
    ----------
    x0 : ndarray, shape (D, 4)
    A, b, H, h : maps at the first sample, shapes (D, 4, 4), (D, 4), ...

    Returns
    -------
    Z0 : ndarray, shape (D, nz)
    """
    D = x0.shape[0]
    dtype = np.result_type(x0, A, H)
    Z0 = np.zeros((D, layout.nz), dtype=dtype)
    Z0[:, :_N_X] = x0
    Z0[:, -1] = 1.0
    xdot0 = np.einsum("dij,dj->di", A, x0) + b
    AA = A @ A
    eye = np.eye(_N_X)
    for g in layout.dynamic_groups:
        wn, zeta = model.dynamics(g).natural(p)
        wn = np.broadcast_to(np.reshape(wn, (-1,)), (D,))
        zeta = np.broadcast_to(np.reshape(zeta, (-1,)), (D,))
        L = 2.0 * zeta * wn
        W = wn * wn
        K = AA + L[:, None, None] * A + W[:, None, None] * eye
        for c in GROUPS[g]:
            # P K = W H_c  <=>  K^T P^T = W H_c^T
            P = np.linalg.solve(np.swapaxes(K, -1, -2), (W[:, None] * H[:, c, :])[..., None])[..., 0]
            cc = h[:, c] - (np.einsum("di,di->d", P, np.einsum("dij,dj->di", A, b))
                            + L * np.einsum("di,di->d", P, b)) / W
            i = layout.slots[c]
            Z0[:, i] = np.einsum("di,di->d", P, x0) + cc
            Z0[:, i + 1] = np.einsum("di,di->d", P, xdot0) / wn
    return Z0
