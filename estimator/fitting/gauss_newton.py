"""Damped Gauss-Newton, stopped by a statistical test.

A sliding window, or a noise realisation of the same flight, starts from the
previous solution, a fraction of a sigma (or a few sigmas) from its own; the
data guesses of a cold start are usually within reach too.  There one
Gauss-Newton step per model evaluation converges in two (warm) to six
(cold) evaluations, and the test that ends it is statistical: the next step
is below ``STEP_TOL`` of every parameter's sigma (the caller may ask for
another fraction), so taking it would change nothing a covariance can see.
After a short step the test is first made with the Jacobian already at hand
(see :func:`gauss_newton`), so a warm fit often needs only one Jacobian.
``scipy.optimize.least_squares`` spends far more Python per iteration than
the model costs on a short window, and ends on relative changes of the cost;
here an iteration costs one small SVD (``benchmarks/README.md``, "Figures behind the constants").

It does not handle bounds beyond refusing them: a step that would leave them,
or a start it cannot improve, ends with ``converged = False`` and the caller
goes on with ``least_squares`` (trust region with bounds) from the best point.

With ``levenberg=True`` neither a rejected step nor one that would leave the
bounds is the end.  A parameter at a bound that the step pushes outward is held
there, and the step of the others solved without it (an active set); a step
that would cross a bound is cut back to it (projected).  The damping
(Levenberg-Marquardt) is kept from step to step: a rejection raises it tenfold,
an accepted step lowers it as far as the linearised model predicted the fall of
the cost (Nielsen's rule); a trial step after a rejection is evaluated without
its Jacobian; only ``MAX_REJECTED`` rejections in a row end the iterations.  The
convergence test is that of the undamped step.  A fit far from the solution with large
residuals (a candidate effect added to a model that misses it) then converges
where the plain steps overshoot, without handing over to ``least_squares``.

With ``levenberg=True`` a step longer than ``CHORD`` sigmas from a fresh Jacobian
also takes its geodesic acceleration (Transtrum and Sethna 2012): the step ``v``
is the first-order term of a path that follows the curved valley of a poorly
determined combination of parameters (the initial pitch rate against the
lift slope, on a model that misses an effect), and the residuals' second
derivative along ``v``, from one evaluation without the Jacobian a tenth of
the way along it, gives the second-order term, ``v + a / 2``.  Where the plain
step left the valley and was rejected, or crawled along it damped one step
per Jacobian, it then follows the valley in fewer Jacobians (the diagnosis's
refits: ``benchmarks/README.md``, section 6).  A probe costs a fraction of an
evaluation with the Jacobian and does not count against ``max_evaluations``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

STEP_TOL = 0.01
"""A fit has converged when its next step is below this fraction of every sigma."""

BEND_TOL = 0.01
"""A Jacobian whose relative change (its bend) over the chord steps exceeds this is
evaluated afresh before the end, whatever the step test: the covariance, and a chord step's
fixed point, are off by about the bend (times a sigma).  It equals ``STEP_TOL`` of the
batch fits; a looser step test (the sliding windows') leaves it as it is.  (A Jacobian
handed in for the start point itself is taken as it is: its bend is not measured.)"""

CHORD = 5.0
"""Within this many sigmas of where it was evaluated a Jacobian serves for further steps
(chord steps), and only the residuals are evaluated at the points they reach."""

MAX_CHORDS = 2
"""Chord steps in a row before the Jacobian is evaluated afresh."""

REACH = 2.0
"""A Jacobian the fit evaluated itself lies within this many sigmas of its solution at the
end: the covariance, and later fits on the same grid, start from it.  A chord step that
converges farther away is followed by a fresh Jacobian.  (A Jacobian handed in, ``jacobian_at``,
is kept wherever its bend shows that it serves.)"""

MAX_REJECTED = 4
"""Rejected (uphill) steps before giving up; each one raises the damping tenfold.  (With
``levenberg=True``: rejections in a row.)"""

GEODESIC_PROBE = 0.1
"""With ``levenberg=True``: the fraction of a step at which the residuals are evaluated for its
geodesic acceleration (the finite difference of their second derivative along it)."""

GEODESIC_RATIO = 0.75
"""With ``levenberg=True``: the longest geodesic acceleration, relative to its step (both with
unit columns), that the step takes; a longer one says the step reaches too far to be corrected,
and the step is taken as it was.  (Transtrum and Sethna reject such a step and raise the
damping, which cost Jacobians here where keeping the step did not: ``benchmarks/README.md``,
section 6.)"""

MIN_DAMPING = 1e-3
"""The damping of the first damped step, relative to the squared singular values of the
Jacobian with unit columns; with ``levenberg=True`` a damping lowered below it becomes zero."""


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
        Model evaluations, with or without the Jacobian.
    njev : int
        Jacobian evaluations.
    message : str
    jacobian_at : ndarray
        Where the last Jacobian was evaluated: ``x``, or the point one short
        step before it when the chord step from there met the test.
    """

    x: np.ndarray
    cost: float
    converged: bool
    nfev: int
    njev: int
    message: str
    jacobian_at: np.ndarray


def decompose(J):
    """SVD of ``J`` with its columns scaled to unit norm: ``(d, U, s, Vt, keep)``.

    Directions the data do not identify (singular values below 1e-10 of the
    largest) are marked off in ``keep``.
    """
    d = np.linalg.norm(J, axis=0)
    d = np.where(d > 0, d, 1.0)
    U, s, Vt = np.linalg.svd(J / d, full_matrices=False)
    return d, U, s, Vt, s > 1e-10 * s[0]


def _step(r, J, damping, parts):
    """Gauss-Newton (or Levenberg-Marquardt) step and the parameters' sigmas.

    ``parts`` is :func:`decompose` of ``J``; unidentified directions take no step.
    """
    m, n = J.shape
    d, U, s, Vt, keep = parts
    g = U.T @ r
    if damping:
        filt = np.where(keep, s / (s * s + damping), 0.0)
    else:
        filt = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    step = -(Vt.T @ (filt * g)) / d
    # sigma^2 = diag((J^T J)^-1) times the residual variance the linearised model
    # predicts after the step (far from the solution the present one is no noise level)
    var = np.sum((Vt.T * np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)) ** 2, axis=1) / d ** 2
    after = r + J @ step
    scale = after @ after / max(m - n, 1)
    return step, np.sqrt(var * scale)


def accelerated(evaluate, x, r, J, step, damping, parts, lo, hi):
    """``step`` with its geodesic acceleration (module docstring), and the evaluations it took.

    The residuals' second derivative along the step, ``r_vv``, by a finite difference over
    :data:`GEODESIC_PROBE` of it, gives the acceleration ``a`` as the step's own equations
    give the step (``r_vv`` for ``r``), the parameters the step holds at a bound (a zero
    component: :func:`_bounded`) held there too; the step becomes ``v + a / 2``.  Where ``a``
    is longer than :data:`GEODESIC_RATIO` of ``v`` (both with unit columns) the step reaches
    too far for its second-order term to be small, and is left as it was, as it is where the
    probe would leave the bounds or the model overflows there.

    Parameters
    ----------
    evaluate : callable
        As :func:`gauss_newton` takes it; called once, without the Jacobian, at the probe.
    x, r, J : ndarray
        The point, its residuals and its Jacobian.
    step : ndarray
        The step ``v`` from ``x`` (zero where a parameter is held at its bound).
    damping : float
        The step's Levenberg-Marquardt damping.
    parts : tuple
        :func:`decompose` of ``J``.
    lo, hi : ndarray
        The bounds.

    Returns
    -------
    step : ndarray
    evaluations : int
        0 or 1.
    """
    probe = x + GEODESIC_PROBE * step
    free = step != 0.0                # the parameters the active set holds at a bound stay there
    if not free.any() or np.any(probe < lo) or np.any(probe > hi):
        return step, 0
    r_h = evaluate(probe, False)[0]
    if not np.all(np.isfinite(r_h)):
        return step, 1
    h = GEODESIC_PROBE
    r_vv = (2.0 / h) * ((r_h - r) / h - J @ step)
    a = np.zeros_like(step)
    if free.all():
        a, _ = _step(r_vv, J, damping, parts)
    else:
        a[free], _ = _step(r_vv, J[:, free], damping, decompose(J[:, free]))
    d = parts[0]
    if np.linalg.norm(a * d) > GEODESIC_RATIO * np.linalg.norm(step * d):
        return step, 1
    return step + 0.5 * a, 1


def inside(x, lo, hi):
    """``x`` clipped to ``[lo, hi]``, a ``1e-10`` of their span inside (infinite bounds: of 1)."""
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return np.clip(x, lo + 1e-10 * span, hi - 1e-10 * span)


def _bounded(r, J, damping, parts, step, x, lo, hi):
    """``step`` with the parameters at a bound that it pushes outward held there: the step of
    the others is solved again without them (an active set), until none is pushed out."""
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    at_lo, at_hi = x - lo <= 1e-8 * span, hi - x <= 1e-8 * span
    held = (at_lo & (step < 0)) | (at_hi & (step > 0))
    while held.any() and not held.all():
        free = ~held
        sub, _ = _step(r, J[:, free], damping, decompose(J[:, free]))
        step = np.zeros_like(step)
        step[free] = sub
        more = held | (at_lo & (step < 0)) | (at_hi & (step > 0))
        if np.array_equal(more, held):
            return step
        held = more
    return np.zeros_like(step) if held.all() else step


def gauss_newton(evaluate: Callable, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
                 max_evaluations: int = 12, step_tol: float = STEP_TOL,
                 jacobian_at: np.ndarray | None = None, levenberg: bool = False,
                 geodesic: bool = True) -> GaussNewtonResult:
    """Minimise ``0.5 |r(x)|^2`` from a start near the solution.

    A step that ends within ``CHORD`` sigmas of where the Jacobian was
    evaluated is a chord step: only the residuals are evaluated where it
    ends, and the next step is computed with the Jacobian at hand (right to
    first order in the distance).  If that step meets the test, the fit has
    converged without a Jacobian at its last point; after ``MAX_CHORDS``
    chord steps, or farther away, the Jacobian is evaluated afresh.  Chord
    steps converge to a point off the solution by about the Jacobian's
    relative change times a sigma: that change (the ``bend``) is estimated
    from how far the residuals departed from the linear prediction, and a
    bend above ``BEND_TOL`` calls for a fresh Jacobian before the end, and
    for plain Gauss-Newton steps from then on.  So does a Jacobian more than
    ``REACH`` sigmas from the point where the test is met.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(x, jacobian) -> (r, J)``: residual vector (m,) and, when
        ``jacobian`` is true, the Jacobian (m, n) (``None`` otherwise).
    x0 : ndarray (n,)
        Start, inside ``[lo, hi]``.
    lo, hi : ndarray (n,)
        Bounds; a step that would cross one ends the iterations unconverged (with
        ``levenberg``: is cut back to it).
    max_evaluations : int
        Model evaluations, the geodesic probes (with ``levenberg``) not counted.
    step_tol : float
        Convergence: every component of the next step below ``step_tol``
        times that parameter's sigma.
    jacobian_at : ndarray (n,), optional
        A point within ``CHORD`` sigmas of ``x0`` whose Jacobian ``evaluate``
        has at hand: the first step is then a chord step from it, and ``x0``
        needs only its residuals.
    levenberg : bool
        Keep and adapt the damping after a rejected step, and hold at a bound the parameters
        a step would push beyond it, instead of ending (module docstring).
    geodesic : bool
        With ``levenberg``: the long steps take their geodesic acceleration (module docstring).

    Returns
    -------
    GaussNewtonResult
    """
    x = np.asarray(x0, dtype=float)
    handed = jacobian_at is not None   # while true, the Jacobian at hand was handed in
    if jacobian_at is None or np.array_equal(jacobian_at, x):
        r, J = evaluate(x, True)
        x_J, njev = x, 0 if handed else 1
    else:
        r, J = evaluate(x, False)[0], evaluate(np.asarray(jacobian_at, dtype=float), True)[1]
        x_J, njev = jacobian_at, 0
    if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
        return GaussNewtonResult(x, np.inf, False, 1, njev, "the model is not finite at the start", x_J)
    cost = 0.5 * float(r @ r)
    nfev, damping, rejected, chords = 1, 0.0, 0, 0
    probes = 0     # levenberg: the evaluations of geodesic probes (residuals only), not limited
    stale, missed = False, False   # levenberg: the Jacobian is not at x; the last trial was rejected
    # the Jacobian's relative change over the chord steps, as their residuals show it (a
    # Jacobian from elsewhere is not trusted until a chord step has measured it)
    bend = 0.0 if x_J is x else np.inf
    chordable = True  # until a bend shows that chord steps would not end at the solution
    parts = None
    while True:
        if parts is None or parts[0] is not J:
            parts = (J, decompose(J))
        step, sigma = _step(r, J, damping, parts[1])
        if levenberg:
            step = _bounded(r, J, damping, parts[1], step, x, lo, hi)
        if levenberg and damping:         # the test is the undamped step's
            plain, sigma = _step(r, J, 0.0, parts[1])
            plain = _bounded(r, J, 0.0, parts[1], plain, x, lo, hi)
            small = np.all(np.abs(plain) <= step_tol * sigma)
        else:
            small = damping == 0.0 and np.all(np.abs(step) <= step_tol * sigma)
        near_end = handed or np.all(np.abs(x - x_J) <= REACH * sigma)
        reached = x_J is x or (bend <= BEND_TOL and near_end)
        if small and reached:
            return GaussNewtonResult(x, cost, True, nfev, njev,
                                     f"the next step is below {step_tol:g} of every sigma", x_J)
        if nfev - probes >= max_evaluations:
            return GaussNewtonResult(x, cost, False, nfev, njev, "evaluation limit reached", x_J)
        near = np.all(np.abs(x - x_J) <= CHORD * sigma)
        if x_J is not x and (small or chords >= MAX_CHORDS or damping or not near or stale):
            r, J = evaluate(x, True)      # the Jacobian here: the one at hand is too far or bent
            x_J, chords, bend, handed, stale = x, 0, 0.0, False, False
            nfev += 1
            njev += 1
            continue
        if levenberg and geodesic and x_J is x and not np.all(np.abs(step) <= CHORD * sigma):
            step, probed = accelerated(evaluate, x, r, J, step, damping, parts[1], lo, hi)
            nfev += probed
            probes += probed
        trial = x + step
        if np.any(trial < lo) or np.any(trial > hi):
            if not levenberg:
                return GaussNewtonResult(x, cost, False, nfev, njev, "a step would leave the bounds", x_J)
            trial = inside(trial, lo, hi)     # projected: the next steps hold it at the bound
            step = trial - x
        short = chordable and damping == 0.0 and np.all(np.abs(trial - x_J) <= CHORD * sigma)
        lean = levenberg and missed and not short   # after a rejection, likely rejected: no Jacobian
        r_new, J_new = evaluate(trial, not (short or lean))
        nfev += 1
        cost_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
        if cost_new <= cost and (short or lean or np.all(np.isfinite(J_new))):
            if short:                     # the chord fixed point is off by about bend sigmas
                change = J @ step
                seen = 2.0 * float(np.linalg.norm(r_new - r - change)) / max(float(np.linalg.norm(change)),
                                                                              1e-300)
                bend = seen if np.isinf(bend) else max(bend, seen)
                chordable = bend <= BEND_TOL
            if levenberg and damping:     # Nielsen: lower the damping as the linear model predicted
                after = r + J @ step       # (the step as taken: projected onto the bounds)
                predicted = cost - 0.5 * float(after @ after)
                rho = (cost - cost_new) / predicted if predicted > 0 else 0.0
                damping *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                damping = 0.0 if damping < 0.01 * MIN_DAMPING else damping
            else:
                damping = 0.0
            x, r, cost = trial, r_new, cost_new
            if short:
                chords += 1
            elif lean:
                stale = True              # its Jacobian next, wherever the one at hand lies
            else:
                J, x_J, chords, handed = J_new, x, 0, False
                njev += 1
            missed = False
            if levenberg:
                rejected = 0
            continue
        rejected += 1
        if rejected > MAX_REJECTED:
            return GaussNewtonResult(x, cost, False, nfev, njev, "no step lowers the cost", x_J)
        if levenberg:
            missed = True
        # Levenberg-Marquardt: shorten the step towards the (scaled) gradient
        damping = max(10.0 * damping, MIN_DAMPING)
