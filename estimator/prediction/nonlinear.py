"""The numerical-integration path for models with nonlinear effects.

Over each sample interval the model is split into its linear part ``M0``
(the linearisation about the zero state, exactly as on the linear path) and
the small nonlinear remainder ``n(Z) = f(Z) - M0 Z``, taken as linear in
time between its values at the interval's two ends.  The step is then an
exponential integrator, exact for the linear part::

    Z[k+1] = expm(F) Z[k] + h (phi1(F) - phi2(F)) n[k] + h phi2(F) n[k+1],   F = M0 h

Its error depends only on how fast the remainder varies, not on the
instruments' stiffness.  The grid is refined so that the remainder is resolved (see
:func:`refinement`).  The implicit equations are solved by Newton's
method on the whole trajectory: linearising ``n`` about the current guess
turns every Newton step into one linear recurrence.  The guess is extended
front to back (continuation in time), so strongly nonlinear spans converge
too.  The Jacobian comes from the linear path's exact sensitivities of the
model linearised about the converged trajectory (the variational equations,
discretised to second order: accurate to about 1e-3 of itself in strongly
nonlinear cases, which steers Gauss-Newton and the Cramer-Rao bounds well).
About the trajectory a nonlinear term's tangents follow the motion even where
the term nearly vanishes, so the knots of their forcing follow the tangents,
not only the system (:func:`estimator.prediction.varying.forcing_knots`).
"""

from __future__ import annotations

import numpy as np

from ..data import FlightData
from ..errors import FitError
from ..model.effects.base import Context
from . import exponentials
from .delays import delayed_states
from .outputs import Prediction
from .system import (Layout, LinearSystem, affine_maps, directional_values, initial_state, sample_context,
                     spectral_bound, split_maps, x0_of)
from .varying import propagate_linear

MAX_ITERATIONS = 60
TOLERANCE = 1e-12


def _system(model, layout, vals, ctx, x_ref, eps):
    """``M`` and ``C`` per sample (no interval averaging), about ``x_ref`` or zero."""
    maps = split_maps(affine_maps(model, vals, ctx, None if x_ref is None else x_ref[None], eps), 0)
    return LinearSystem(model, layout, vals, maps, maps, 0)


def trajectory(model, pset, data, theta, guess=None):
    """Converged augmented-state history ``Z`` (N, nz) and the output map about it."""
    layout = Layout.of(model)
    vals = directional_values(pset, theta, [])
    ctx = sample_context(data)
    h = np.diff(data.t)
    N = data.n
    lin_s = _system(model, layout, vals, ctx, None, 1.0)
    M0s = lin_s.M                                     # linear part at the samples
    M0 = 0.5 * (M0s[:-1] + M0s[1:])                   # per interval, as on the linear path
    F = M0 * h[:, None, None]
    s = exponentials.substeps(spectral_bound(model, layout, vals, M0) * h)
    Phi, p1, p2 = exponentials.phi_batch(F, s)
    G0 = (p1 - p2) * h[:, None, None]
    G1 = p2 * h[:, None, None]

    x0 = x0_of(vals, 1)
    def z0_about(x):
        eps = 1e-3 * max(1.0, float(np.max(np.abs(x))))
        maps0 = [m[:, 0] for m in affine_maps(model, vals, Context(ctx.vehicle, ctx.V[:, :1],
                 ctx.qbar[:, :1], ctx.p[:, :1], ctx.pdot[:, :1]), x[None, None, :], eps)]
        return initial_state(model, layout, vals, x0, *maps0)[0][0].real

    if guess is None or guess.shape != (N, layout.nz):
        z = exponentials.recur(Phi, z0_about(x0[0].real))
    else:
        z = guess.copy()
    k = N if guess is not None else min(N, max(64, N // 16))
    eye = np.eye(layout.nz)
    previous = None                                    # the last change over the same front
    for _ in range(MAX_ITERATIONS):
        x_ref = z[:, :4].copy()
        x_ref[k:] = 0.0                                # beyond the converged front: linear part
        eps = 1e-3 * max(1.0, float(np.max(np.abs(x_ref))))
        Nb = _system(model, layout, vals, ctx, x_ref, eps).M - M0s
        W = eye - G1 @ Nb[1:]
        P = np.linalg.solve(W, Phi + G0 @ Nb[:-1])
        z_new = exponentials.recur(P, z0_about(x_ref[0]))
        if not np.all(np.isfinite(z_new)):
            raise FitError("the nonlinear model's trajectory diverges at these parameter values")
        scale = max(float(np.max(np.abs(z_new[:k, :4]))), 1e-300)
        change = float(np.max(np.abs(z_new[:k, :4] - z[:k, :4]))) / scale
        z = z_new
        if change < TOLERANCE or within(change, previous):
            if k == N:
                return z
            k = min(N, 2 * k)
            change = None
        previous = change
    raise FitError(f"the nonlinear model's trajectory did not converge in {MAX_ITERATIONS} "
                   "Newton iterations; try a shorter span")


def within(change: float, previous: float | None) -> bool:
    """The iterate a Newton step of relative ``change`` reached lies within :data:`TOLERANCE`
    of the converged trajectory: the steps contract by ``q = change / previous`` (the step
    before, over the same front), and a contraction's iterate lies within ``q / (1 - q)`` of its
    step from the fixed point (the a-posteriori bound).  Newton's steps contract quadratically,
    so the bound usually spares the last step, one below the tolerance by orders of magnitude
    that changes nothing (``1e-15`` after ``1e-10``)."""
    if previous is None or previous <= 0.0:
        return False
    q = change / previous
    return q < 0.5 and change * q / (1.0 - q) < TOLERANCE


def refinement(model, pset, data, theta) -> int:
    """Sub-intervals per sample interval for the nonlinear path.

    The remainder varies up to about three times the fastest vehicle
    frequency; the grid is refined until that is resolved to 0.15 rad per
    step (the scheme's error falls as the square of the refinement).
    """
    layout = Layout(dynamic_groups=(), slots={}, nz=5)   # vehicle block only
    vals = directional_values(pset, theta, [])
    sys0 = _system(model, layout, vals, sample_context(data), None, 1.0)
    rho = spectral_bound(model, layout, vals, sys0.M)
    worst = float(np.max(3.0 * rho[:-1] * np.diff(data.t)))
    return int(min(8, max(1, np.ceil(worst / 0.15))))


def refined(data, m: int):
    """The data's grid with ``m - 1`` virtual samples inside each interval."""
    if m == 1:
        return data
    t = data.t
    frac = np.arange(m) / m
    tf = np.concatenate([(t[:-1, None] + np.diff(t)[:, None] * frac).ravel(), t[-1:]])
    cond = [np.interp(tf, t, a) for a in (data.V, data.qbar, data.p)]
    return FlightData(tf, np.zeros((tf.size, 4)), *cond, data.vehicle)


def predict_nonlinear(model, pset, data, theta, jacobian, guess=None):
    """Outputs and sensitivities of a nonlinear model (see module docstring)."""
    m = refinement(model, pset, data, theta)
    fine = refined(data, m)
    if guess is not None and m > 1 and guess.shape[0] == data.n:     # on the data's grid: onto the fine one
        guess = np.stack([np.interp(fine.t, data.t, guess[:, j]) for j in range(guess.shape[1])], axis=1)
    if guess is not None and guess.shape[0] != fine.n:
        guess = None
    z = trajectory(model, pset, fine, theta, guess)
    y = _outputs(model, pset, fine, theta, z)[::m]
    if not jacobian:            # the outputs are the trajectory's: the linearisation is for the Jacobian
        return Prediction(y, None, pset.free_names, z)
    quasi = propagate_linear(model, pset, fine, theta, jacobian, x_ref=z[:, :4])
    return Prediction(y, quasi.jac[::m], quasi.names, z)


def _outputs(model, pset, data, theta, z):
    """Outputs read off the converged trajectory (the maps about it are exact there)."""
    layout = Layout.of(model)
    vals = directional_values(pset, theta, [])
    eps = 1e-3 * max(1.0, float(np.max(np.abs(z[:, :4]))))
    system = _system(model, layout, vals, sample_context(data), z[:, :4], eps)
    M = 0.5 * (system.M[:-1] + system.M[1:])
    rho = spectral_bound(model, layout, vals, M)
    zc, _ = delayed_states(model, system, vals, M, rho, z, None, np.array([], dtype=int), 0, data.t)
    return np.stack([np.einsum("kj,kj->k", system.C[:, c, :], zc[c]) for c in range(4)], axis=1)
