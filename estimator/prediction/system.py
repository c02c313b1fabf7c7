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
from functools import lru_cache

import numpy as np

from ..data import GROUPS, FlightData
from ..model.effects.base import Context, Motion
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..model.rigid_body import STATE_NAMES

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
        Linearisation point for a nonlinear model (central differences);
        without it the model is taken as affine in the state and read off
        exactly at the zero and unit states.
    eps : float
        Difference step (any value is exact for an affine model).

    Returns
    -------
    A : (D, N, 4, 4), b : (D, N, 4), H : (D, N, 4, 4), h : (D, N, 4)
    """
    central = x_ref is not None
    # columns: the reference state, then +eps (and, about x_ref, -eps) along each state
    n_cols = 1 + _N_X * (2 if central else 1)
    basis = np.zeros((1, 1, n_cols, _N_X))
    for i in range(_N_X):
        basis[..., 1 + i, i] = eps
        if central:
            basis[..., 1 + _N_X + i, i] = -eps
    X = basis if x_ref is None else x_ref[:, :, None, :] + basis
    x = Motion(X[..., 0], X[..., 1], X[..., 2], X[..., 3])
    u, xdot = model.sensor_inputs(x, p, ctx)
    shape = np.broadcast_shapes(*(np.shape(a) for a in (*u, xdot.v, xdot.w, xdot.q, xdot.r)),
                                X.shape[:-1])
    F = _stack((xdot.v, xdot.w, xdot.q, xdot.r), shape)   # (D, N, 4, n_cols)
    U = _stack(u, shape)
    out = []
    for G in (F, U):
        g0 = G[..., 0]
        if central:
            J = (G[..., 1:1 + _N_X] - G[..., 1 + _N_X:]) / (2.0 * eps)
            g0 = g0 - np.einsum("...ij,...j->...i", J, np.broadcast_to(x_ref, g0.shape[:-1] + (_N_X,)))
        else:   # affine in x: exact
            J = (G[..., 1:] - g0[..., None]) / eps
        out += [J, g0]
    return tuple(out)


def _split(a, Q):
    """Real value (direction 0) and tangents ``(N, Q, ...)`` of a complex-step array."""
    a = np.asarray(a)
    if not np.iscomplexobj(a) or a.shape[0] == 1 or Q == 0:
        real = np.real(a[0]) if a.ndim else np.real(a)
        return real, None
    return a[0].real, np.ascontiguousarray(np.moveaxis(a[1:].imag / H_STEP, 0, 1))


def _split_scalar(v, Q):
    """Value and ``(Q,)`` tangent of a complex-step parameter (array or float)."""
    a = np.ravel(np.asarray(v))
    if np.iscomplexobj(a) and a.size == Q + 1 and Q:
        return float(a[0].real), a[1:].imag / H_STEP
    return float(np.real(a[0])), np.zeros(Q)


def split_maps(maps, Q):
    """``affine_maps`` as ``((A, dA), (b, db), (H, dH), (h, dh))``: values and
    tangents ``(N, Q, ...)`` (``None`` without derivative directions)."""
    return tuple(_split(m, Q) for m in maps)


H_STEP = 1e-20
"""Complex-step size: derivatives are exact to rounding for any small step."""


class LinearSystem:
    """``Z' = M Z`` per interval and ``y = C Z`` per sample, with tangents.

    Built from complex-step maps: direction 0 is the value, directions
    ``1..Q`` the derivatives with respect to ``Q`` parameters.  The
    derivative of ``M`` is never formed; :meth:`dM_times` applies it to
    vectors from the small derivative maps (``dA, db, dH, dh`` and the
    instrument parameters), which is what the propagation needs.

    Parameters
    ----------
    model, layout
    p : mapping
        Complex-step parameter values (``(1+Q, 1, 1)`` arrays or floats).
    mid : tuple
        ``affine_maps`` at the interval-mean conditions (for ``M``), split
        into values and tangents by :func:`split_maps`.
    sample : tuple
        The same at the sample conditions (for ``C``).
    Q : int
        Number of derivative directions.
    """

    def __init__(self, model: Model, layout: Layout, p, mid, sample, Q: int):
        self.layout = layout
        self.Q = Q
        (A, dA), (b, db), (H, dH), (h, dh) = mid
        K = A.shape[0]
        nz = layout.nz
        self.inst = []   # (y1 index, channel, group) for channels with dynamics
        M = np.zeros((K, nz, nz))
        M[:, :_N_X, :_N_X] = A
        M[:, :_N_X, -1] = b
        self._wn = {}
        for g in layout.dynamic_groups:
            wn, zeta = model.dynamics(g).natural(p)
            wn0, dwn = _split_scalar(wn, Q)
            z0, dz = _split_scalar(zeta, Q)
            self._wn[g] = (wn0, z0, dwn, 2.0 * (dz * wn0 + z0 * dwn))
            for c in GROUPS[g]:
                i = layout.slots[c]
                M[:, i, i + 1] = wn0
                M[:, i + 1, i] = -wn0
                M[:, i + 1, i + 1] = -2.0 * z0 * wn0
                M[:, i + 1, :_N_X] = wn0 * H[:, c, :]
                M[:, i + 1, -1] = wn0 * h[:, c]
                self.inst.append((i, c, g))
        self.M = M
        self._mid = (dA, db, H, h, dH, dh)

        (Hs, dHs), (hs, dhs) = sample[2:]
        N = Hs.shape[0]
        C = np.zeros((N, 4, nz))
        bias0 = np.zeros(4)
        self._dbias = np.zeros((Q, 4))
        for c, bias in enumerate(model.biases(p)):
            bias0[c], self._dbias[:, c] = _split_scalar(bias, Q)
        self.direct = [c for c in range(4) if c not in layout.slots]
        for c in range(4):
            if c in layout.slots:
                C[:, c, layout.slots[c]] = 1.0
            else:
                C[:, c, :_N_X] = Hs[:, c, :]
                C[:, c, -1] = hs[:, c]
            C[:, c, -1] += bias0[c]
        self.C = C
        self._sample = (dHs, dhs)

    def maps_at(self, index) -> tuple:
        """The intervals' maps that :meth:`dM_times` reads, gathered for the intervals ``index``
        once, for repeated products with the same intervals (its ``at``)."""
        return tuple(None if a is None else a[index] for a in self._mid)

    def dM_times(self, Z: np.ndarray, index=None, *, at: tuple | None = None) -> np.ndarray:
        """``[dM/dtheta_j @ Z[k]]`` for all j: shape ``(K, nz, Q)``.

        Parameters
        ----------
        Z : ndarray (K, nz)
        index : ndarray of int, optional
            Which intervals' ``M`` each row of ``Z`` belongs to (default: all).
        at : tuple, optional
            :meth:`maps_at` of those intervals, gathered already (``index`` is then not read).
        """
        if at is not None:
            dA, db, H, h, dH, dh = at
        elif index is not None:
            dA, db, H, h, dH, dh = self.maps_at(index)
        else:
            dA, db, H, h, dH, dh = self._mid
        K = Z.shape[0]
        Q = self.Q
        out = np.zeros((K, self.layout.nz, Q))
        if Q == 0:
            return out
        x = Z[:, :_N_X]
        one = Z[:, -1]
        if dA is not None:
            out[:, :_N_X, :] = np.swapaxes(
                (dA.reshape(K, Q * _N_X, _N_X) @ x[:, :, None]).reshape(K, Q, _N_X)
                + db * one[:, None, None], 1, 2)
        if self.inst:
            u = (H @ x[:, :, None])[:, :, 0] + h * one[:, None]          # instrument inputs
            du = None
            if dH is not None:
                du = (dH.reshape(K, Q * 4, _N_X) @ x[:, :, None]).reshape(K, Q, 4) + dh * one[:, None, None]
            for i, c, g in self.inst:
                wn, zeta, dwn, dL = self._wn[g]
                y1, y2 = Z[:, i], Z[:, i + 1]
                out[:, i, :] = dwn[None, :] * y2[:, None]
                term = dwn[None, :] * (u[:, c][:, None] - y1[:, None]) - dL[None, :] * y2[:, None]
                if du is not None:
                    term = term + wn * du[:, :, c]
                out[:, i + 1, :] = term
        return out

    def dC_times(self, Z: np.ndarray, index=None) -> np.ndarray:
        """``[dC/dtheta_j @ Z[k]]``: shape ``(N, 4, Q)``; ``index`` picks the samples' maps."""
        dHs, dhs = self._sample
        if index is not None and dHs is not None:
            dHs, dhs = dHs[index], dhs[index]
        N = Z.shape[0]
        out = np.broadcast_to(self._dbias.T[None, :, :] * Z[:, -1, None, None], (N, 4, self.Q)).copy()
        if dHs is not None and self.direct:
            x = Z[:, :_N_X]
            d = (dHs.reshape(N, self.Q * 4, _N_X) @ x[:, :, None]).reshape(N, self.Q, 4) \
                + dhs * Z[:, -1, None, None]
            for c in self.direct:
                out[:, c, :] += d[:, :, c]
        return out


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
    G : ndarray, shape (nz, 4)
        ``dZ0/dx0`` of direction 0 (``Z0`` is affine in the state).
    """
    D = x0.shape[0]
    groups = layout.dynamic_groups
    nat = [model.dynamics(g).natural(p) for g in groups]
    # complex wherever a direction is: the state, the maps or an instrument's own wn, zeta
    dtype = np.result_type(x0, A, b, H, h, *(np.asarray(v) for pair in nat for v in pair))
    Z0 = np.zeros((D, layout.nz), dtype=dtype)
    Z0[:, :_N_X] = x0
    Z0[:, -1] = 1.0
    G = np.zeros((layout.nz, _N_X))
    G[:_N_X] = np.eye(_N_X)
    if not layout.dynamic_groups:
        return Z0, G
    # the vectors every channel's row P_i meets: x0, x0', A b, b
    A, b, H, h = (_lead(m, D) for m in (A, b, H, h))
    xdot0 = (A @ x0[:, :, None])[:, :, 0] + b
    vecs = np.stack((x0, xdot0, (A @ b[:, :, None])[:, :, 0], b), axis=2)      # (D, 4, 4)
    wn = np.stack([_lead(np.reshape(w, (-1,)), D) for w, _ in nat])          # (groups, D)
    zeta = np.stack([_lead(np.reshape(z, (-1,)), D) for _, z in nat])
    L = 2.0 * zeta * wn
    W = wn * wn
    K = (A @ A)[None] + L[:, :, None, None] * A[None] + W[:, :, None, None] * np.eye(_N_X)
    chans = np.array([GROUPS[g] for g in groups])                           # (groups, 2)
    # P K = W H_c  <=>  K^T P^T = W H_c^T: every group's two channels in one solve
    rhs = W[:, :, None, None] * np.swapaxes(H[:, chans, :], 0, 1).swapaxes(-1, -2)   # (groups, D, 4, 2)
    Pg = np.linalg.solve(np.swapaxes(K, -1, -2), rhs)
    PV = np.swapaxes(Pg, -1, -2) @ vecs[None]                              # (groups, D, 2, 4)
    cc = np.swapaxes(h[:, chans], 0, 1) - (PV[..., 2] + L[:, :, None] * PV[..., 3]) / W[:, :, None]
    for k, g in enumerate(groups):
        idx = np.array([layout.slots[c] for c in GROUPS[g]])
        Z0[:, idx] = PV[k, :, :, 0] + cc[k]
        Z0[:, idx + 1] = PV[k, :, :, 1] / wn[k, :, None]
        G[idx] = Pg[k, 0].T.real
        G[idx + 1] = (Pg[k, 0].T @ A[0]).real / wn[k, 0].real
    return Z0, G


def directional_values(pset: ParameterSet, theta: np.ndarray, cols, shape_tail=(1, 1)):
    """Parameter values with one complex-step direction per column in ``cols``.

    Returns a dict ``name -> value``; free values are arrays of shape
    ``(1 + len(cols),) + shape_tail``, direction 0 unperturbed (real without
    any direction).
    """
    D = 1 + len(cols)
    th = np.repeat(np.asarray(theta, dtype=complex if len(cols) else float)[:, None], D, axis=1)
    for d, c in enumerate(cols):
        th[c, d + 1] += 1j * H_STEP
    vals = pset.expand(th)
    return {k: (np.reshape(v, (D,) + shape_tail) if np.ndim(v) else v) for k, v in vals.items()}


def value_direction(vals):
    """Direction 0 of :func:`directional_values`, real: the parameter values themselves."""
    return {k: (np.real(v[:1]) if np.ndim(v) else v) for k, v in vals.items()}


def sample_context(data: FlightData) -> Context:
    """Sample-time conditions, shaped ``(1, N, 1)``."""
    return Context(data.vehicle, data.V[None, :, None], data.qbar[None, :, None],
                   data.p[None, :, None], data.pdot[None, :, None])


def first_context(data: FlightData) -> Context:
    """The first sample's conditions, shaped ``(1, 1, 1)`` (constant conditions: all of them)."""
    return Context(data.vehicle, data.V[:1, None, None], data.qbar[:1, None, None], data.p[:1, None, None],
                   data.pdot[:1, None, None])


def spectral_bound(model: Model, layout: Layout, p, M: np.ndarray) -> np.ndarray:
    """Upper bound of the spectral radius of each ``M[k]`` (1/s)."""
    A = M[:, :4, :4]
    A2 = A @ A
    A4 = A2 @ A2
    rho = np.abs(A4).sum(axis=1).max(axis=1) ** 0.25
    for g in layout.dynamic_groups:
        wn, zeta = model.dynamics(g).natural(p)
        wn, zeta = float(np.real(np.ravel(wn)[0])), float(np.real(np.ravel(zeta)[0]))
        # |lambda| = wn when underdamped, wn (zeta + sqrt(zeta^2 - 1)) when overdamped
        rho = np.maximum(rho, wn * max(1.0, zeta + np.sqrt(max(zeta * zeta - 1.0, 0.0))))
    return rho


@lru_cache(maxsize=256)
def _columns(names: tuple) -> np.ndarray:
    out = np.array([i for i, n in enumerate(names) if n not in STATE_NAMES], dtype=int)
    out.flags.writeable = False
    return out


def parameter_columns(names) -> np.ndarray:
    """Columns of ``names`` that are not initial states: the complex-step directions."""
    return _columns(tuple(names))


def initial_sensitivity(Z0: np.ndarray, G: np.ndarray, names, other: np.ndarray) -> np.ndarray:
    """``dZ0/dtheta`` (nz, P) from :func:`initial_state`: the complex-step directions of
    ``Z0`` for the parameter columns ``other``, ``G`` for the initial states."""
    S0 = np.zeros((Z0.shape[1], len(names)))
    S0[:, other] = (Z0[1:].imag / H_STEP).T
    for j, n in enumerate(STATE_NAMES):
        if n in names:
            S0[:, names.index(n)] = G[:, j]
    return S0


def x0_of(vals, D):
    """The initial state ``v0, w0, q0, r0`` of every direction, shape ``(D, 4)``."""
    return np.stack([_lead(np.reshape(vals[n], (-1,)), D) for n in STATE_NAMES], axis=1)


def _lead(a, D):
    """``a`` with its leading axis broadcast to ``D`` (left alone when it has it)."""
    a = np.asarray(a)
    return a if a.shape[:1] == (D,) else np.broadcast_to(a, (D,) + a.shape[1:])
