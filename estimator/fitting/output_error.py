"""The output-error fit of the exact model, cold (from data guesses) or warm (from a previous fit).

:func:`fit` makes the data guesses (:mod:`.start`), tries the start strategies
(:mod:`.strategy`) and checks the result (:mod:`.checks`); :func:`refit` starts
from a previous solution.  Both end in :func:`.solver.solve`.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable, Mapping

import numpy as np

from ..data import FlightData
from ..errors import FitError, ParameterError
from ..model.model import Model
from ..model.parameters import Entry, ParameterSet
from ..threads import single_blas_thread
from . import solver
from .checks import better_fit, degenerate, missed_oscillation
from .filter_error import METHODS, PROCESS_NOISE_KINDS, fit_filter_error
from .gauss_newton import STEP_TOL
from .result import FitProgress, FitResult
from .slide import slid
from .start import initial_state, starting_values
from .strategy import direct_start, dynamics_parameters, frequency_start, ideal_sensor_model, movable


def parameters_for(model: Model, previous: ParameterSet | None = None) -> ParameterSet:
    """The model's parameter set, taking values and status from ``previous``.

    Names that ``previous`` does not have keep their defaults; this is how a
    solution carries over when an effect is added or removed.

    Parameters
    ----------
    model : Model
    previous : ParameterSet, optional
        Values, free status and given marks to carry over, by name.

    Examples
    --------
    >>> from estimator import Model, parameters_for
    >>> before = Model(["trim"]).default_parameters().with_value("Cma", -1.1).fixed("Cm0", 0.01)
    >>> after = parameters_for(Model(["trim", "gyro_dynamics"]), before)
    >>> after["Cma"].value, after["Cm0"].free, after["gyro_wn"].value
    (-1.1, False, 200.0)
    """
    out = model.default_parameters()
    if previous is None:
        return out
    entries = list(out.entries)
    index = {e.name: i for i, e in enumerate(entries)}
    for e in previous.entries:
        if e.name in index and e.tie is None:
            mine = entries[index[e.name]]
            entries[index[e.name]] = Entry(mine.declaration, mine.declaration.clipped(e.value), e.free,
                                            given=e.given)
    return ParameterSet(tuple(entries)).resolved()


@single_blas_thread
def fit(model: Model, data: FlightData, params: ParameterSet | None = None, *,
        weights: Mapping[str, float] | None = None, guess: bool = True,
        max_passes: int = 8, max_evaluations: int = 200, method: str = "output-error",
        process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS,
        progress: Callable[[FitProgress], None] | None = None) -> FitResult:
    """Fit ``model`` to ``data``.

    Parameters
    ----------
    model : Model
    data : FlightData
    params : ParameterSet, optional
        Starting values and status (default: the model's defaults); values the user gave
        (:attr:`~estimator.model.parameters.Entry.given`) are never replaced by data guesses.
    weights : mapping, optional
        Explicit weights ``{"q": 1, "r": 1, "ay": 1, "az": 1}`` on the squared
        residuals; default is maximum likelihood.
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
    method : {"output-error", "filter-error"}
        ``"filter-error"`` refines the output-error fit with process noise in the model
        (:func:`estimator.fitting.filter_error.fit_filter_error`): for flights pushed around by
        turbulence.
    process_noise : tuple of str
        With ``"filter-error"``: the kinds of process noise estimated, ``"gusts"`` and
        ``"moment"`` (:data:`~estimator.fitting.filter_error.PROCESS_NOISE_KINDS`, both by
        default); the others are held at zero.
    progress : callable, optional
        Called with a :class:`~estimator.fitting.result.FitProgress` after each model
        evaluation, whichever start it belongs to (what a long fit's progress line shows).

    Returns
    -------
    FitResult

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> data = rec.flight_data()
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> for name, value in rec.instruments().items():      # the handbook values, known
    ...     params = params.fixed(name, value)
    >>> result = fit(model, data, params)
    >>> result.converged, round(result.value("Cma"), 3), round(result.sigma("Cma"), 4)
    (True, -1.103, 0.0002)
    >>> {c: round(s.rms / s.sigma, 3) for c, s in result.channels.items()}   # maximum likelihood
    {'q': 1.0, 'r': 1.0, 'ay': 1.0, 'az': 1.0}
    """
    if method not in METHODS:
        raise FitError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    if method == "filter-error" and weights is not None:
        raise FitError("the filter-error method estimates the measurement noise: explicit weights do not apply")
    t0 = time.perf_counter()
    params = model.default_parameters() if params is None else params
    if set(params) != {p.name for p in model.declarations}:
        raise ParameterError("parameter set does not belong to the model; use parameters_for()")
    if not params.free_names:
        raise FitError("no free parameter to fit")
    result = None
    if guess:
        ideal = ideal_sensor_model(model)
        lag_free = set(params.free_names) - {p.name for p in ideal.declarations}
        ideal_first = ideal.effects != model.effects and bool(lag_free)
        if ideal_first and lag_free <= dynamics_parameters(model):
            result = direct_start(model, data, params, weights, max_passes, max_evaluations, progress)
        if result is None:
            # the ideal-sensor fit's own minimum is the lagged one: its guesses stay lagged
            params = starting_values(model, data, params, weights, unlag=None if ideal_first else "known")
        if result is None and ideal_first:
            first = solver.solve(ideal, data, parameters_for(ideal, params), weights=weights, max_passes=2,
                          max_evaluations=max_evaluations, tol=1e-6, progress=progress,
                          stage="ideal-sensor start")
            if degenerate(first, data):
                first = better_fit(first, frequency_start(ideal, data, parameters_for(ideal, params),
                                                          weights, max_evaluations, progress=progress))
            params = params.with_values(params.clipped(movable(params, first)))
    if result is None:
        result = solver.solve(model, data, params, weights=weights, max_passes=max_passes,
                       max_evaluations=max_evaluations, newton_first=True, progress=progress)
    missed = missed_oscillation(result, data)
    if guess and (degenerate(result, data) or missed):
        retry = frequency_start(model, data, params, weights, max_evaluations, max_passes, progress)
        better = better_fit(result, retry)
        if better is not result:
            result, missed = better, missed_oscillation(better, data)
    reasons = degenerate(result, data)
    if reasons:
        result = replace(result, warnings=result.warnings + (
            "degenerate fit (" + "; ".join(reasons) + "): give starting values with --guess",))
    if missed:
        result = replace(result, warnings=result.warnings + (missed,))
    result = _timed(result, time.perf_counter() - t0)
    if method == "filter-error":
        return fit_filter_error(result, data, process_noise=process_noise)
    return result


@single_blas_thread
def refit(result: FitResult, data: FlightData, model: Model | None = None, *,
          weights: Mapping[str, float] | None = None, max_passes: int = 8, max_evaluations: int = 200,
          tol: float = 1e-9, step_tol: float = STEP_TOL) -> FitResult:
    """Fit again from a previous solution (warm start, no data guesses).

    For a span that starts inside the previous one (a sliding window), the
    initial state comes from the previous fit's state history at the new
    start, and the previous outputs and Jacobian slide on to the new span
    (:func:`estimator.fitting.slide.slid`); otherwise from the new data's first
    samples.  On the same grid the previous Jacobian serves as it is.

    Parameters
    ----------
    result : FitResult
        The previous fit.
    data : FlightData
    model : Model, optional
        The model to fit (default: the previous fit's); values carry over by name.
    weights, max_passes, max_evaluations : optional
        As :func:`fit` takes them.
    tol : float
        ``least_squares``' tolerance, where the Gauss-Newton steps fail.
    step_tol : float
        The Gauss-Newton step test, as a fraction of every sigma.

    Returns
    -------
    FitResult

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> data = rec.flight_data()
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> for name, value in rec.instruments().items():      # the handbook values, known
    ...     params = params.fixed(name, value)
    >>> from estimator import refit
    >>> first = fit(model, data, params)
    >>> other = read_recording(bundled("table1.mcap")).flight_data()      # the same flight without noise
    >>> again = refit(first, other)                     # from the first solution, no data guesses
    >>> again.converged, abs(again.value("Cza") - (-1.4468)) < 1e-6
    (True, True)
    >>> refit(first, other, stp_tol=0.1)
    Traceback (most recent call last):
    ...
    TypeError: refit() got an unexpected keyword argument 'stp_tol'
    """
    model = model or result.model
    t0 = time.perf_counter()
    params = parameters_for(model, result.parameters)
    state = result.state_at(float(data.t[0]))
    if state is None:
        state = initial_state(data, params)
    params = params.with_values({k: v for k, v in state.items()
                                 if k in params.free_names and np.isfinite(v)})
    sigma = None if weights else [c.sigma for c in result.channels.values()]
    handoff = result.handoff
    known = outputs = None
    if handoff is not None and model == result.model:
        if handoff.jacobian.serves(data, params):     # the same grid: another noise realisation
            known, outputs = handoff.jacobian, handoff.solution
        else:                                         # the next sliding window: start where it slid to
            known = slid(handoff, model, params, data)
            if known is not None:
                params = params.with_values(params.clipped(dict(zip(params.free_names, known.theta))))
    out = solver.solve(model, data, params, weights=weights, max_passes=max_passes,
                max_evaluations=max_evaluations, tol=tol, sigma=sigma, newton_first=True, known=known,
                outputs=outputs, step_tol=step_tol)
    return _timed(out, time.perf_counter() - t0)


def _timed(result: FitResult, seconds: float) -> FitResult:
    return replace(result, fit_seconds=seconds)


