"""Output-error fit of the exact model: Gauss-Newton steps (:mod:`estimator.gauss_newton`),
``scipy.optimize.least_squares`` where they do not converge inside the bounds.

Weighting is maximum likelihood by default: the per-channel noise variances
are estimated from the residuals and the fit is repeated until they settle,
to 1% or to their own statistical precision ``1/sqrt(2N)`` (the relaxation
algorithm of Iliff and Maine).  Explicit weights multiply the
squared residuals instead, and the covariance then takes the sandwich form.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Mapping

import numpy as np
from scipy.optimize import least_squares

from .covariance import covariances, with_estimates
from .effects.base import Stage
from .errors import FitError, ParameterError, SpinfitError
from .gauss_newton import STEP_TOL, GaussNewtonResult, gauss_newton
from .model import Model
from .parameters import Entry, ParameterSet
from .predict import predict
from .reuse import Reuse
from .residuals import modes
from .results import FitResult, Linearisation, channel_stats, misfit
from .slide import slid
from .start import channel_sigmas, dominant_frequency, frequency_guess, residual_floor, starting_values
from .vehicle import GROUPS, FlightData

_SETTLED = 0.01   # relative change of the noise sigmas that ends the ML passes (at least)


def parameters_for(model: Model, previous: ParameterSet | None = None) -> ParameterSet:
    """The model's parameter set, taking values and status from ``previous``.

    Names that ``previous`` does not have keep their defaults; this is how a
    solution carries over when an effect is added or removed.
    """
    out = model.default_parameters()
    if previous is None:
        return out
    entries = list(out.entries)
    index = {e.name: i for i, e in enumerate(entries)}
    for e in previous.entries:
        if e.name in index and e.tie is None:
            mine = entries[index[e.name]]
            entries[index[e.name]] = Entry(mine.declaration, mine.declaration.clipped(e.value), e.free)
    return ParameterSet(tuple(entries)).resolved()


def ideal_sensor_model(model: Model) -> Model:
    """The model without instrument dynamics and delays."""
    return Model(e for e in model.effects
                 if model.instances[model.effects.index(e)].stage not in (Stage.DYNAMICS, Stage.DELAY))


def fit(model: Model, data: FlightData, params: ParameterSet | None = None, *,
        weights: Mapping[str, float] | None = None, keep=(), guess: bool = True,
        max_passes: int = 8, max_evaluations: int = 200) -> FitResult:
    """Fit ``model`` to ``data``.

    Parameters
    ----------
    model : Model
    data : FlightData
    params : ParameterSet, optional
        Starting values and status (default: the model's defaults).
    weights : mapping, optional
        Explicit weights ``{"q": 1, "r": 1, "ay": 1, "az": 1}`` on the squared
        residuals; default is maximum likelihood.
    keep : iterable of str
        Parameters whose given values must not be replaced by data guesses.
    guess : bool
        Start from data-based guesses, unlagged where the instruments'
        dynamics are known.  When instrument dynamics alone are to be
        estimated, the fit first starts from guesses unlagged at the
        instruments' starting values; where that fit fails, and when delays
        are estimated, from the ideal-sensor solution.
    max_passes : int
        Maximum noise-variance passes.
    max_evaluations : int
        Per pass, maximum model evaluations.

    Returns
    -------
    FitResult
    """
    t0 = time.perf_counter()
    params = model.default_parameters() if params is None else params
    if set(params) != {p.name for p in model.declarations}:
        raise ParameterError("parameter set does not belong to the model; use parameters_for()")
    if not params.free_names:
        raise FitError("no free parameter to fit")
    warnings: list[str] = []
    result = None
    if guess:
        ideal = ideal_sensor_model(model)
        lag_free = set(params.free_names) - {p.name for p in ideal.declarations}
        ideal_first = ideal.effects != model.effects and bool(lag_free)
        if ideal_first and lag_free <= _dynamics_names(model):
            result = _unlagged_first(model, data, params, weights, keep, max_passes, max_evaluations,
                                     warnings)
        if result is None:
            # the ideal-sensor fit's own minimum is the lagged one: its guesses stay lagged
            params = starting_values(model, data, params, keep, weights,
                                     unlag=None if ideal_first else "known")
        if result is None and ideal_first:
            first = _solve(ideal, data, parameters_for(ideal, params), weights, 2,
                           max_evaluations, [], tol=1e-6)
            if degenerate(first, data):
                first = better_fit(first, _from_frequency(ideal, data, parameters_for(ideal, params),
                                                          weights, max_evaluations, keep))
            params = params.with_values(params.clipped(_movable(params, first, keep)))
    if result is None:
        result = _solve(model, data, params, weights, max_passes, max_evaluations, warnings,
                        newton_first=True)
    missed = missed_oscillation(result, data)
    if guess and (degenerate(result, data) or missed):
        retry = _from_frequency(model, data, params, weights, max_evaluations, keep, max_passes)
        better = better_fit(result, retry)
        if better is not result:
            result, missed = better, missed_oscillation(better, data)
    reasons = degenerate(result, data)
    if reasons:
        result = replace(result, warnings=result.warnings + (
            "degenerate fit (" + "; ".join(reasons) + "): give starting values with --guess",))
    if missed:
        result = replace(result, warnings=result.warnings + (missed,))
    return _timed(result, time.perf_counter() - t0)


def _dynamics_names(model: Model) -> set[str]:
    """The parameters of the model's instrument dynamics."""
    return {n for g in GROUPS if (e := model.dynamics(g)) is not None for n in (e.wn, e.zeta)}


DIRECT_MISFIT = 2.0
"""A fit straight from the unlagged guesses (:func:`_unlagged_first`) is kept only where its
residuals lie on the data's noise floor: their mean square over the floor's, averaged over the
channels, at most this.  At the right minimum it is 0.9-1.3 on Table 1 (60 fits, starts from
40 to 2000 rad/s) and on the long flight's windows; the wrong minima that a start far below the
instrument's frequency finds give 6e4-1.4e5.  A model that misses an effect stays above it even
at its minimum, and is fitted as before."""


DIRECT_EVALUATIONS = 1
"""Model evaluations a pass of that fit may spend in ``least_squares`` where its Gauss-Newton
steps fail: one, so that the attempt ends there.  From a start in the right basin they converge
in 2-4 evaluations; where they fail the start is in another, and the ideal-sensor start is the
answer (on Table 1 from gyro starts 5 times too low or 10 times too high, a failed attempt adds
11-23 ms, 25-45 %, to the fit; with 12 evaluations about 44 ms, with 200 up to 330)."""


def _unlagged_first(model, data, params, weights, keep, max_passes, max_evaluations, warnings):
    """The fit straight from starting values unlagged at the free instruments' own starting
    values, if it converges to a fit that is neither degenerate nor off the measured
    oscillation and leaves residuals on the noise floor (:data:`DIRECT_MISFIT`); None
    otherwise, and the caller starts from the ideal-sensor fit instead.

    With the lag undone at the instruments' guessed frequency and damping the
    coefficients start near their own values rather than at the lagged minimum, and the
    ideal-sensor fit (10-15 evaluations of ``least_squares``) is saved.
    """
    own: list[str] = []
    try:
        start = starting_values(model, data, params, keep, weights, unlag="guessed")
        result = _solve(model, data, start, weights, max_passes, min(max_evaluations, DIRECT_EVALUATIONS),
                        own, newton_first=True)
    except SpinfitError:
        return None
    if not result.converged or degenerate(result, data) or missed_oscillation(result, data):
        return None
    if not misfit(result, channel_sigmas(data.y)) <= DIRECT_MISFIT:      # the noise floor, kept above zero
        return None
    warnings.extend(own)
    return result


def missed_oscillation(result: FitResult, data: FlightData) -> str | None:
    """Whether the fitted vehicle has no mode at the rates' dominant oscillation.

    The strongest peak of the measured ``q + i r`` spectrum (body axes)
    should be one of the model's two body-axis modes: within 30 % of its
    frequency, or one spectral bin for short windows.  When it is not, the
    fit has settled on another minimum (a vanished or unstable stiffness),
    or the data are dominated by something that is no rigid-body mode.
    """
    f = dominant_frequency(data)
    if f is None or f == 0.0:
        return None
    omega = abs(2 * np.pi * f)
    resolution = 2 * np.pi / (data.t[-1] - data.t[0])
    found = modes(result.model, result.parameters, data)
    if any(abs(omega - m.omega) <= max(0.3 * m.omega, resolution) for m in found):
        return None
    have = ", ".join(f"{m.hz:.2f}" for m in found) or "none"
    return (f"no mode of the fitted vehicle (body axes: {have} Hz) is at the measured rates' "
            f"dominant oscillation ({abs(f):.2f} Hz): another minimum, or the rates are dominated "
            "by something else (vibration?); try --guess Cma=...")


def degenerate(result: FitResult, data: FlightData) -> list[str]:
    """Why a fit has collapsed onto a meaningless solution, if it has.

    A lateral velocity beyond half the speed (an angle of attack beyond
    30 degrees for a small-angle model), or a static stability and lift
    slope that both vanished.
    """
    out = []
    V = float(np.median(data.V))
    for n in ("v0", "w0"):
        if n in result.free_names and abs(result.value(n)) > 0.5 * V:
            out.append(f"{n} = {result.value(n):.3g} m/s against V = {V:.3g} m/s")
    if all(n in result.free_names for n in ("Cma", "Cza")) and \
            abs(result.value("Cma")) < 1e-3 and abs(result.value("Cza")) < 1e-3:
        out.append("Cma and Cza both vanished")
    return out


def _movable(params: ParameterSet, result: FitResult, keep) -> dict:
    return {k: v for k, v in result.parameters.values().items()
            if k in params and params[k].tie is None and params[k].free and k not in keep}


def better_fit(a: FitResult, b: FitResult | None) -> FitResult:
    """The fit with the higher likelihood (the lower sum of log residual variances)."""
    if b is None:
        return a
    score = lambda r: sum(np.log(max(c.rms, 1e-300)) for c in r.channels.values())
    return b if (score(b) < score(a) or not a.converged) and b.converged else a


def _from_frequency(model, data, params, weights, max_evaluations, keep, max_passes=2):
    """A fit started from the rates' dominant frequency, with the state at rest."""
    guess = {k: v for k, v in frequency_guess(data, params).items()
             if k in params.free_names and k not in keep}
    if "Cma" not in guess:
        return None
    try:
        return _solve(model, data, params.with_values(params.clipped(guess)), weights, max_passes,
                      max_evaluations, [])
    except SpinfitError:
        return None


def refit(result: FitResult, data: FlightData, model: Model | None = None, **kw) -> FitResult:
    """Fit again from a previous solution (warm start, no data guesses).

    For a span that starts inside the previous one (a sliding window), the
    initial state comes from the previous fit's state history at the new
    start, and the previous outputs and Jacobian slide on to the new span
    (:func:`estimator.slide.slid`); otherwise from the new data's first
    samples.  On the same grid the previous Jacobian serves as it is.

    Keywords: ``weights``, ``max_passes``, ``max_evaluations`` and ``tol`` as
    :func:`fit` has them, and ``step_tol``, the Gauss-Newton step test
    (fraction of every sigma, default ``STEP_TOL``).
    """
    model = model or result.model
    t0 = time.perf_counter()
    params = parameters_for(model, result.parameters)
    state = result.state_at(float(data.t[0]))
    if state is None:
        from .start import initial_state
        state = initial_state(data, params)
    params = params.with_values({k: v for k, v in state.items()
                                 if k in params.free_names and np.isfinite(v)})
    sigma = None if kw.get("weights") else [c.sigma for c in result.channels.values()]
    lin = result.linearisation
    known = None
    if lin is not None and model == result.model:
        if lin.serves(data, params):          # the same grid: another noise realisation
            known = lin
        else:                                 # the next sliding window: start where it slid to
            known = slid(lin, model, params, data)
            if known is not None:
                params = params.with_values(params.clipped(dict(zip(params.free_names, known.theta))))
    out = _solve(model, data, params, kw.get("weights"), kw.get("max_passes", 8),
                 kw.get("max_evaluations", 200), [], tol=kw.get("tol", 1e-9), sigma=sigma,
                 newton_first=True, known=known, step_tol=kw.get("step_tol", STEP_TOL))
    return _timed(out, time.perf_counter() - t0)


def _timed(result: FitResult, seconds: float) -> FitResult:
    return replace(result, fit_seconds=seconds)


def _interior(x, lo, hi):
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return np.clip(x, lo + 1e-10 * span, hi - 1e-10 * span)


def _solve(model, data, params, weights, max_passes, max_evaluations, warnings,
           tol: float = 1e-9, sigma=None, newton_first: bool = False, known=None,
           step_tol: float = STEP_TOL) -> FitResult:
    """One fit from ``params`` as given; ``sigma`` (4,) starts the ML noise passes.

    ``newton_first``: Gauss-Newton steps (:mod:`estimator.gauss_newton`) first,
    ending when the next step is below ``step_tol`` of every sigma, and
    ``least_squares`` only if they do not converge inside the bounds;
    otherwise ``least_squares`` alone (``tol`` is its tolerance).  ``known``:
    a :class:`~estimator.results.Linearisation` on this grid, whose Jacobian
    serves the first step (and its solution's outputs, if it has one, the
    residuals there).
    """
    names = params.free_names
    P = len(names)
    lo, hi = params.bounds()
    x = _interior(params.vector(), lo, hi)
    if weights is not None:
        max_passes = 1
    floor = residual_floor(data.y)
    if weights is None and sigma is not None:
        sig = np.maximum(np.asarray(sigma, dtype=float), floor)
    else:
        sig = channel_sigmas(data.y, weights)       # checks explicit weights

    outputs: dict = {}
    full: dict = {} if known is None else {known.theta.tobytes(): known.prediction}
    if known is not None and known.solution is not None:   # on this grid the outputs there are known too
        outputs[known.solution[0].tobytes()] = known.solution[1]
    last: dict = {}    # the latest accepted state history: the nonlinear path starts from it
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
            made[True] += 1
            last["states"] = full[key].states
            return full[key]
        if key not in outputs:
            outputs.clear()
            outputs[key] = predict(model, params, data, v, jacobian=False, guess=last.get("states"),
                                   reuse=reuse)
            made[False] += 1
        return outputs[key]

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
                res = gauss_newton(fun_jac, x, lo, hi, step_tol=step_tol, jacobian_at=held)
            x = res.x
        if res is None or not res.converged:
            try:
                with np.errstate(over="ignore", invalid="ignore"):   # a rejected trial step may overflow
                    res = least_squares(fun, x, jac=jac, bounds=(lo, hi), x_scale="jac", method="trf",
                                        ftol=tol, xtol=tol, gtol=tol, max_nfev=max_evaluations)
            except ValueError as exc:
                raise FitError(f"the model cannot be evaluated at the starting values ({exc}); "
                               "give better guesses with --guess") from None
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
    cov, cov_coloured = covariances(linear.jac, e, sig, names, warnings)
    fitted = with_estimates(params, x, cov, lo, hi, warnings)
    ok = res.converged if isinstance(res, GaussNewtonResult) else res.status > 0
    converged = bool(ok and np.all(np.isfinite(x)))
    return FitResult(
        model=model, parameters=fitted, covariance=cov, covariance_coloured=cov_coloured,
        t=data.t, y=data.y,
        prediction=pred.y, channels=channel_stats(data.y, e, np.where(np.isfinite(sig), sig, np.nan)),
        converged=converged, iterations=made[True], evaluations=made[True] + made[False],
        cost=float(res.cost), message=str(res.message), passes=passes,
        weighting="explicit" if weights is not None else "ml", warnings=tuple(warnings),
        states=None if pred.states is None else pred.states[:, :4].copy(),
        linearisation=Linearisation(np.array(jac_at, dtype=float), linear,
                                    (data.t, data.V, data.qbar, data.p), data.vehicle,
                                    Linearisation.held_part(params),
                                    solution=(np.array(x, dtype=float), pred)))
