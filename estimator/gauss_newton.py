"""Damped Gauss-Newton, stopped by a statistical test.

A sliding window, or a noise realisation of the same flight, starts from the
previous solution, a fraction of a sigma (or a few sigmas) from its own; the
data guesses of a cold start are usually within reach too.  There one
Gauss-Newton step per model evaluation converges in two (warm) to six
(cold) evaluations, and the test that ends it is statistical: the next step
is below ``STEP_TOL`` of every parameter's sigma, so taking it would change
nothing a covariance can see.  ``scipy.optimize.least_squares`` spends about
0.25 ms of Python per iteration and ends on relative changes of the cost; here
an iteration costs one small SVD.

It does not handle bounds beyond refusing them: a step that would leave them,
or a start it cannot improve, ends with ``converged = False`` and the caller
goes on with ``least_squares`` (trust region with bounds) from the best point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

STEP_TOL = 0.01
"""A fit has converged when its next step is below this fraction of every sigma."""

MAX_REJECTED = 4
"""Rejected (uphill) steps before giving up; each one raises the damping tenfold."""


@dataclass(frozen=True)
class GaussNewtonResult:
    """Where the iterations ended.

    Attributes
    ----------
    x : ndarray
        The last accepted point (the final, tiny step is not taken).
    cost : float
        ``0.5 * r @ r`` at ``x``.
    converged : bool
        The step test was met inside the bounds.
    nfev : int
        Model evaluations (each with its Jacobian).
    njev : int
        Accepted points, the start included.
    message : str
    """

    x: np.ndarray
    cost: float
    converged: bool
    nfev: int
    njev: int
    message: str


def _step(r, J, damping):
    """Gauss-Newton (or Levenberg-Marquardt) step and the parameters' sigmas.

    Columns are scaled to unit norm; directions the data do not identify
    (singular values below 1e-10 of the largest) take no step.
    """
    m, n = J.shape
    d = np.linalg.norm(J, axis=0)
    d = np.where(d > 0, d, 1.0)
    U, s, Vt = np.linalg.svd(J / d, full_matrices=False)
    keep = s > 1e-10 * s[0]
    g = U.T @ r
    if damping:
        filt = np.where(keep, s / (s * s + damping), 0.0)
    else:
        filt = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    step = -(Vt.T @ (filt * g)) / d
    # sigma^2 = diag((J^T J)^-1) times the residual variance
    var = np.sum((Vt.T * np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)) ** 2, axis=1) / d ** 2
    scale = r @ r / max(m - n, 1)
    return step, np.sqrt(var * scale)


def gauss_newton(fun_jac: Callable, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
                 max_evaluations: int = 12, step_tol: float = STEP_TOL) -> GaussNewtonResult:
    """Minimise ``0.5 |r(x)|^2`` from a start near the solution.

    Parameters
    ----------
    fun_jac : callable
        ``fun_jac(x) -> (r, J)``: residual vector (m,) and Jacobian (m, n).
    x0 : ndarray (n,)
        Start, inside ``[lo, hi]``.
    lo, hi : ndarray (n,)
        Bounds; a step that would cross one ends the iterations unconverged.
    max_evaluations : int
    step_tol : float
        Convergence: every component of the next step below ``step_tol``
        times that parameter's sigma.

    Returns
    -------
    GaussNewtonResult
    """
    x = np.asarray(x0, dtype=float)
    r, J = fun_jac(x)
    if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
        return GaussNewtonResult(x, np.inf, False, 1, 1, "the model is not finite at the start")
    cost = 0.5 * float(r @ r)
    nfev, njev, damping, rejected = 1, 1, 0.0, 0
    while True:
        step, sigma = _step(r, J, damping)
        if damping == 0.0 and np.all(np.abs(step) <= step_tol * sigma):
            return GaussNewtonResult(x, cost, True, nfev, njev,
                                     f"the next step is below {step_tol:g} of every sigma")
        if nfev >= max_evaluations:
            return GaussNewtonResult(x, cost, False, nfev, njev, "evaluation limit reached")
        trial = x + step
        if np.any(trial < lo) or np.any(trial > hi):
            return GaussNewtonResult(x, cost, False, nfev, njev, "a step would leave the bounds")
        r_new, J_new = fun_jac(trial)
        nfev += 1
        cost_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
        if cost_new <= cost and np.all(np.isfinite(J_new)):
            x, r, J, cost = trial, r_new, J_new, cost_new
            njev += 1
            damping = 0.0
            continue
        rejected += 1
        if rejected > MAX_REJECTED:
            return GaussNewtonResult(x, cost, False, nfev, njev, "no step lowers the cost")
        # Levenberg-Marquardt: shorten the step towards the (scaled) gradient
        damping = max(10.0 * damping, 1e-3)
