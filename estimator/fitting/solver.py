"""One output-error fit from given values: Gauss-Newton steps, ``least_squares`` where they fail.

Weighting is maximum likelihood by default: the per-channel noise variances
are estimated from the residuals and the fit is repeated until they settle,
to 1% or to their own statistical precision ``1/sqrt(2N)`` (the relaxation
algorithm of Iliff and Maine).  Explicit weights multiply the squared
residuals instead, and the covariance then takes the sandwich form.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable, Iterable, Mapping

import numpy as np
from scipy.optimize import least_squares

from ..data import FlightData
from ..errors import FitError
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..prediction.paths import predict
from ..prediction.reuse import Reuse
from .covariance import covariances, with_estimates
from .gauss_newton import STEP_TOL, GaussNewtonResult, gauss_newton, inside
from .noise import channel_sigmas, residual_floor
from .result import Evaluation, FitProgress, FitResult, Handoff, Linearisation, channel_stats

_SETTLED = 0.01   # relative change of the noise sigmas that ends the ML passes (at least)
KEEP_SENSITIVITIES = 10_000
"""Up to this many samples a fit keeps its predictions' state sensitivities, which its handoff
carries to a sliding window or a recursion (:class:`~estimator.fitting.result.Handoff`); a
longer fit (a whole flight) drops them: ``8 nz P`` bytes a sample, three times the Jacobian's."""

_CHECK = "check the vehicle constants and the flight conditions, or give better guesses with --guess"


def solve(model: Model, data: FlightData, params: ParameterSet, *,
          weights: Mapping[str, float] | None = None, max_passes: int = 8, max_evaluations: int = 200,
          warnings: Iterable[str] = (), tol: float = 1e-9, sigma=None, newton_first: bool = False,
          known: Linearisation | None = None, outputs: Evaluation | None = None,
          step_tol: float = STEP_TOL, progress: Callable[[FitProgress], None] | None = None,
          stage: str = "fit", levenberg: bool = False, coloured: bool = True,
          guess: np.ndarray | None = None) -> FitResult:
    """One fit from ``params`` as given, with no data guesses and no second start.

    Parameters
    ----------
    model : Model
    data : FlightData
    params : ParameterSet
        The start and the status (free, fixed, tied) of every parameter.
    weights : mapping, optional
        Explicit weights on the squared residuals (one pass); default maximum likelihood.
    max_passes : int
        Maximum noise-variance passes.
    max_evaluations : int
        Per pass, maximum model evaluations of ``least_squares``.
    warnings : iterable of str
        Warnings the result starts with.
    tol : float
        ``least_squares``' tolerance.
    sigma : array-like (4,), optional
        The channels' noise sigmas the maximum-likelihood passes start from.
    newton_first : bool
        Gauss-Newton steps (:mod:`estimator.fitting.gauss_newton`) first, ending when the
        next step is below ``step_tol`` of every sigma, and ``least_squares`` only if they do
        not converge inside the bounds; otherwise ``least_squares`` alone.
    known : Linearisation, optional
        Outputs and Jacobian on this grid, whose Jacobian serves the first step.
    outputs : Evaluation, optional
        Outputs on this grid computed already (an earlier fit's solution): the residuals
        there are not evaluated again.
    step_tol : float
        The Gauss-Newton step test, as a fraction of every sigma.
    progress : callable, optional
        Called with a :class:`~estimator.fitting.result.FitProgress` after each model
        evaluation (a long fit's progress line; no I/O here).
    stage : str
        The :attr:`~estimator.fitting.result.FitProgress.stage` it reports.
    levenberg : bool
        With ``newton_first``: the Gauss-Newton steps keep a Levenberg-Marquardt damping after
        a rejected step and hold the parameters a step would push out at their bounds
        (:func:`~estimator.fitting.gauss_newton.gauss_newton`).  Where they do not converge
        either, the pass starts over from where it started with the plain steps and then
        ``least_squares``, as without it: the attempt costs its evaluations and changes
        nothing.
    coloured : bool
        False leaves :attr:`~estimator.fitting.result.FitResult.covariance_coloured` out (all
        NaN), for a fit judged by its cost and white sigmas alone.
    guess : ndarray, optional
        A nearby state history (:attr:`~estimator.prediction.outputs.Prediction.states`, as
        :func:`~estimator.prediction.paths.predict` takes it) that the nonlinear path starts
        its iterations from until the fit has one of its own.

    Returns
    -------
    FitResult
    """
    warnings = list(warnings)
    names = params.free_names
    P = len(names)
    lo, hi = params.bounds()
    x = inside(params.vector(), lo, hi)
    if weights is not None:
        max_passes = 1
    floor = residual_floor(data.y)
    if weights is None and sigma is not None:
        sig = np.maximum(np.asarray(sigma, dtype=float), floor)
    else:
        sig = channel_sigmas(data.y, weights)       # checks explicit weights

    computed: dict = {} if outputs is None else {np.asarray(outputs.theta).tobytes(): outputs.prediction}
    full: dict = {} if known is None else {known.theta.tobytes(): known.prediction}
    last: dict = {} if guess is None else {"states": guess}   # the nonlinear path starts from it
    made = {True: 0, False: 0}    # predictions computed, with and without the Jacobian
    reuse = Reuse()               # a Jacobian at a point whose outputs are known: their work is done

    def evaluate(v, jacobian=True):
        """Model at ``v``; the Jacobian only when asked (trial steps need none).

        A trial step far from the solution may make the model overflow: its
        residuals are then not finite and the optimiser shortens the step.
        """
        with np.errstate(over="ignore", invalid="ignore"):
            return _evaluate(v, jacobian)

    def _evaluate(v, jacobian):
        key = v.tobytes()
        if key in full:
            return full[key]
        if jacobian:
            while len(full) >= 2:   # keep the newest two: a rejected last trial leaves the solution
                full.pop(next(iter(full)))
            full[key] = predict(model, params, data, v, jacobian=True, guess=last.get("states"), reuse=reuse)
            if data.n > KEEP_SENSITIVITIES:
                full[key] = replace(full[key], sensitivities=None)
            made[True] += 1
            last["states"] = full[key].states
            report(full[key])
            return full[key]
        if key not in computed:
            computed.clear()
            computed[key] = predict(model, params, data, v, jacobian=False, guess=last.get("states"),
                                    reuse=reuse)
            made[False] += 1
            report(computed[key])
        return computed[key]

    def report(pred):
        if progress is not None:
            cost = 0.5 * float(np.sum(((pred.y - data.y) / sig) ** 2))
            progress(FitProgress(stage, made[True] + made[False], made[True], passes, cost, data.n))

    eager = model.linear and data.n * P <= 20000   # small problems: evaluate f and J together
    passes = 0
    res = None
    settled = weights is not None
    for passes in range(1, max_passes + 1):
        inv = 1.0 / sig

        def fun(v):   # trust-region steps are mostly accepted: the Jacobian comes along
            with np.errstate(over="ignore", invalid="ignore"):
                return ((evaluate(v, jacobian=eager).y - data.y) * inv).ravel()

        def jac(v):
            return (evaluate(v).jac * inv[None, :, None]).reshape(-1, P)

        def fun_jac(v, jacobian):   # Gauss-Newton asks for the Jacobian only where it needs it
            p = evaluate(v, jacobian=jacobian)
            r = ((p.y - data.y) * inv).ravel()
            return r, (p.jac * inv[None, :, None]).reshape(-1, P) if jacobian else None

        # the Jacobian at hand: the previous pass's (other weights), or one on this grid from before
        if isinstance(res, GaussNewtonResult) and res.converged:
            held = res.jacobian_at
        else:
            held = known.theta if known is not None and passes == 1 else None
        res = None
        if newton_first:   # Gauss-Newton steps; the trust region if they fail
            with np.errstate(over="ignore", invalid="ignore"):
                res = gauss_newton(fun_jac, x, lo, hi, step_tol=step_tol, jacobian_at=held,
                                   levenberg=levenberg)
                if levenberg and not res.converged:   # start over as without: nothing changes
                    res = gauss_newton(fun_jac, x, lo, hi, step_tol=step_tol, jacobian_at=held)
            x = res.x
        if res is None or not res.converged:
            try:
                with np.errstate(over="ignore", invalid="ignore"):   # a rejected trial step may overflow
                    res = least_squares(fun, x, jac=jac, bounds=(lo, hi), x_scale="jac", method="trf",
                                        ftol=tol, xtol=tol, gtol=tol, max_nfev=max_evaluations)
            except ValueError as exc:
                raise FitError(f"the model cannot be evaluated at the starting values ({exc}); "
                               f"{_CHECK}") from None
            x = res.x
        if weights is not None:
            break
        e = evaluate(x, jacobian=False).y - data.y
        new = np.maximum(np.sqrt(np.mean(e ** 2, axis=0)), floor)
        change = np.max(np.abs(np.log(new / sig)))
        sig = new
        # settled: changing less than 1%, or than the estimates' own precision 1/sqrt(2N)
        if change < max(_SETTLED, 1.0 / np.sqrt(2.0 * data.n)):
            settled = True
            break
    if not settled:
        warnings.append(f"noise variances still changing after {passes} passes")

    pred = evaluate(x, jacobian=False)          # the Jacobian may come from one short step before
    jac_at = res.jacobian_at if isinstance(res, GaussNewtonResult) else x
    e = data.y - pred.y
    linear = evaluate(jac_at)                   # outputs and Jacobian where the covariance comes from
    if not (np.all(np.isfinite(pred.y)) and np.all(np.isfinite(linear.jac))):
        raise FitError(f"the model is not finite where the fit ended; {_CHECK}")
    try:
        with np.errstate(over="ignore", invalid="ignore"):     # overflowed: LinAlgError below
            cov, cov_coloured = covariances(linear.jac, e, sig, names, warnings, coloured=coloured)
    except np.linalg.LinAlgError:
        raise FitError(f"the parameters' information matrix is not finite where the fit ended; {_CHECK}") from None
    fitted = with_estimates(params, x, cov, lo, hi, warnings)
    ok = res.converged if isinstance(res, GaussNewtonResult) else res.status > 0
    converged = bool(ok and np.all(np.isfinite(x)))
    return FitResult(
        model=model, parameters=fitted, covariance=cov, covariance_coloured=cov_coloured,
        t=data.t, y=data.y,
        prediction=pred.y, channels=channel_stats(data.y, e, np.where(np.isfinite(sig), sig, np.nan)),
        converged=converged, jacobians=made[True], evaluations=made[True] + made[False],
        cost=float(res.cost), message=str(res.message), passes=passes,
        weighting="explicit" if weights is not None else "ml", warnings=tuple(warnings),
        states=None if pred.states is None else pred.states[:, :4].copy(),
        handoff=Handoff(Linearisation(np.array(jac_at, dtype=float), linear, (data.t, data.V, data.qbar, data.p),
                                      data.vehicle, Linearisation.held_part(params)),
                        Evaluation(np.array(x, dtype=float), pred)))

