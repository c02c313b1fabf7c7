"""The filter-error method: maximum likelihood with a Kalman filter inside, for a flight pushed
around by turbulence.

The output-error fit takes every misfit for measurement noise.  A real flight
is also pushed around by gusts and carries dynamics no model has; its
residuals are then coloured and large, and the output-error sigmas far too
small.  The filter-error method (Maine and Iliff; Jategaonkar, "Flight Vehicle
System Identification", ch. 5) lets process noise into the force and moment
equations (:mod:`estimator.prediction.filter`) and maximises the likelihood
of the filter's innovations::

    -log L = 1/2 sum_k nu_k' S^-1 nu_k + N/2 log det S + const

jointly over the model's free parameters, the process noise (the gusts'
variance and correlation time, the disturbance's intensity) and the
measurement-noise variances, by Fisher
scoring (Gauss-Newton on the likelihood, with the exact information
``sum dnu' S^-1 dnu + N/2 tr(S^-1 dS S^-1 dS)``), the variances held
non-negative.  It starts from the output-error solution, the measurement noise
at the data's noise floor and the process noise where a search along each of
its kinds puts the likelihood highest.  With no process noise the innovations
are the output-error residuals and the two methods agree.

The covariance is the inverse of that information: the Cramer-Rao bound of
the filter-error likelihood, which counts what the process noise does to the
information in the data.
"""

from __future__ import annotations

import time

import numpy as np

from ..data import CHANNELS, FlightData
from ..errors import DataError, FitError
from ..model.parameters import Parameter, ParameterSet
from ..prediction.filter import NOISE_NAMES, Innovations, Noise, applies, innovations
from ..threads import single_blas_thread
from .coloured import information_inverse
from .gauss_newton import STEP_TOL
from .noise import channel_sigmas
from .result import ChannelStats, FitResult

INF = float("inf")

PROCESS_NOISE = (
    Parameter("gust_variance", 0.0, (0.0, INF), "rad^2",
              "variance of the gusts on the angles of attack and sideslip (filter error)"),
    Parameter("gust_tau", 0.05, (1e-4, 100.0), "s", "correlation time of the gusts (filter error)"),
    Parameter("q_moment", 0.0, (0.0, INF), "rad^2/s^3",
              "intensity of a white pitch and yaw angular-acceleration disturbance (filter error)"),
)
"""The process noise the filter-error method estimates beside the model's parameters."""

PROCESS_NOISE_NAMES = tuple(p.name for p in PROCESS_NOISE)
assert PROCESS_NOISE_NAMES == NOISE_NAMES[:3]

PROCESS_NOISE_KINDS = ("gusts", "moment")
"""The kinds of process noise: ``gusts`` (``gust_variance``, ``gust_tau``) and ``moment`` (``q_moment``)."""



def unknown_kinds(kinds) -> str | None:
    """Why ``kinds`` is not a choice among :data:`PROCESS_NOISE_KINDS` (None where it is): the
    one message of every caller that takes kinds of process noise."""
    unknown = sorted(set(kinds) - set(PROCESS_NOISE_KINDS))
    if unknown:
        return f"process noise {', '.join(unknown)}: expected some of {', '.join(PROCESS_NOISE_KINDS)}"
    return None


METHODS = ("output-error", "filter-error")
"""The estimation methods a fit can take."""

MAX_ITERATIONS = 40
"""Fisher-scoring steps before the fit gives up."""

MAX_LOG_STEP = 2.0
"""The largest step of a logarithm (a correlation time, a measurement variance) in one iteration."""

LIKELIHOOD_TOL = 1e-3
"""A fit has also converged when its next step would raise the log-likelihood by less than this:
a parameter the data hardly determine (a gust's correlation time where the gusts are faint)
may otherwise creep along for many steps that change nothing."""

GUST_TAU_SAMPLES = 10.0
"""Lower bound of the gusts' correlation time ``gust_tau``, in sample intervals (dimensionless, at
least 1).  A Gauss-Markov gust that decorrelates within a few samples is white at the sampling
rate; it reaches the accelerometers directly (as the loads it brings), so the likelihood cannot
tell it from their measurement noise and takes their measurement variances towards zero.  Ten
samples keep the gusts to the band the vehicle's dynamics shape (at 100 Hz, 0.1 s: 30 m of air at
300 m/s)."""

MEASUREMENT_FLOOR = 0.5
"""Lower bound of each channel's measurement-noise sigma, as a fraction of the white-noise floor
the data's fourth differences measure (:func:`estimator.fitting.noise.noise_floor`;
dimensionless, in [0, 1)).  The filter's gain on a channel approaches one (``diag K C -> 1``, the
Maine-Iliff bound) as its measurement variance approaches zero: the filter then follows that
channel's samples and explains their noise by process noise.  The fourth differences measure the
noise at the top of the band, where a right model leaves nothing else; the bound admits a
measurement noise half that, and stops the variance walking to zero where the noise is not quite
white (an anti-alias filter, vibration) or where white-looking gusts could stand for it.
0 lets the variances go to zero."""

_STEPS = (1e-2, 1.0, 1e2)
"""Multiples of each kind of process noise's scale tried to start it (and zero)."""

_TAUS = (0.05, 0.5)
"""Gust correlation times (s) tried to start it."""


def _scales(data: FlightData, params: ParameterSet, floor: np.ndarray) -> tuple[float, float]:
    """The levels at which each process noise begins to matter: a moment disturbance that moves
    the rates by their noise over one sample interval, and gusts that move them by as much at
    the weathercock frequency ``sqrt(M_alpha)``."""
    h = float(np.median(np.diff(data.t)))
    rates = float(np.mean(floor[:2] ** 2))
    veh = data.vehicle
    m_alpha = float(np.mean(data.qbar)) * veh.ref_area * veh.diameter * abs(params["Cma"].value) / veh.inertia_lateral
    return rates / max(m_alpha, 1e-12), rates / h


def gust_tau_floor(data: FlightData) -> float:
    """The smallest gust correlation time (s) a filter-error fit of ``data`` takes:
    :data:`GUST_TAU_SAMPLES` sample intervals, and at least the declared bound of ``gust_tau``."""
    h = float(np.median(np.diff(data.t)))
    return max(PROCESS_NOISE[1].bounds[0], GUST_TAU_SAMPLES * h)


def _trials(u, step, lo, hi):
    """The points a step tries, in turn: the whole step held inside the bounds; then, where that
    crossed a bound, the step stopped where it first reaches one, and halved twice from there
    (a variance driven to zero at once may not be where the likelihood is highest)."""
    yield np.clip(u + step, lo, hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = np.where(step < 0, (lo - u) / step, np.where(step > 0, (hi - u) / step, np.inf))
    alpha = float(np.min(reach, initial=np.inf))
    if alpha < 1.0:
        for k in range(3):
            yield np.clip(u + alpha * 0.5 ** k * step, lo, hi)


def _start_noise(model, pset, data, theta, floor, kinds=PROCESS_NOISE_KINDS) -> Noise:
    """The measurement noise at the floor; the disturbance, then the gusts, where the likelihood
    is highest along each (those of ``kinds`` only; the others at zero)."""
    r = floor ** 2
    gust, moment = _scales(data, pset, floor)
    tau_lo = gust_tau_floor(data)
    tau0 = max(PROCESS_NOISE[1].default, tau_lo)
    taus = sorted({max(tau, tau_lo) for tau in _TAUS})
    kept = {}                                           # the transitions per correlation time

    def cost(noise: Noise) -> float:
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                out = innovations(model, pset, data, theta, noise, jacobian=False, reuse=kept.get(noise.gust_tau))
        except (DataError, np.linalg.LinAlgError, ValueError):
            return INF
        kept[noise.gust_tau] = out.transitions
        return out.cost if np.isfinite(out.cost) else INF

    best_m = 0.0
    if "moment" in kinds:
        best_m = min((cost(Noise(0.0, tau0, k * moment, r)), k * moment) for k in (0.0,) + _STEPS)[1]
    if "gusts" not in kinds:
        return Noise(0.0, tau0, best_m, r)
    best = min((cost(Noise(k * gust, tau, best_m, r)), k * gust, tau) for k in _STEPS for tau in taus)
    if not best[0] < cost(Noise(0.0, tau0, best_m, r)):
        return Noise(0.0, tau0, best_m, r)
    return Noise(best[1], best[2], best_m, r)


@single_blas_thread
def fit_filter_error(start: FitResult, data: FlightData, *, max_iterations: int = MAX_ITERATIONS,
                     step_tol: float = STEP_TOL, process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS,
                     measurement_floor: float = MEASUREMENT_FLOOR) -> FitResult:
    """Fit ``start``'s model to ``data`` by the filter-error method, from the output-error fit
    ``start`` (see module docstring; ``estimator.fit(..., method="filter-error")`` makes both).

    Parameters
    ----------
    start : FitResult
        An output-error fit of a linear model without delays to ``data``: the values it starts
        from and the status (free, fixed, tied) of every parameter.
    data : FlightData
        The span: with constant flight conditions and uniform sampling the filter's gain is its
        steady state's, otherwise it follows the conditions (:func:`estimator.prediction.filter.innovations`).
    max_iterations : int
        Fisher-scoring steps at most.
    step_tol : float
        Converged when the next step is below this fraction of every sigma.
    process_noise : tuple of str
        The kinds of process noise estimated (:data:`PROCESS_NOISE_KINDS`); the others are held
        at zero. Fewer kinds leave the data less to explain by noise instead of by the model.
    measurement_floor : float
        The smallest measurement-noise sigma of each channel, as a fraction of its noise floor
        (:data:`MEASUREMENT_FLOOR`); 0 lets the variances go to zero.

    Returns
    -------
    FitResult
        ``method`` ``"filter-error"``; its parameters hold ``gust_variance``, ``gust_tau`` and
        ``q_moment`` beside the model's, its prediction is the filter's one-step prediction (the residuals are
        the innovations) and each channel's ``sigma`` the measurement noise estimated.

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from estimator.fitting.filter_error import fit_filter_error
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> for name, value in rec.instruments().items():
    ...     params = params.fixed(name, value)
    >>> data = rec.flight_data()
    >>> result = fit_filter_error(fit(model, data, params), data)
    >>> result.method, result.converged, round(result.value("Cma"), 3), result.value("gust_variance")
    ('filter-error', True, -1.103, 0.0)
    """
    t0 = time.perf_counter()
    model = start.model
    why = applies(model, data)
    if why:
        raise FitError(why)
    if start.method != "output-error" or not np.array_equal(start.t, data.t):
        raise FitError("the filter-error fit starts from an output-error fit of the same data")
    pset = start.parameters
    names = pset.free_names
    P = len(names)
    floor = channel_sigmas(data.y)
    why = unknown_kinds(process_noise)
    if why:
        raise FitError(why)
    noise = _start_noise(model, pset, data, pset.vector(), floor, tuple(process_noise))
    # the working coordinates: the gusts' correlation time and the measurement variances by their
    # logarithms (positive, of any scale); the variance and the intensity as they are, at least 0
    logs = np.zeros(P + len(NOISE_NAMES), dtype=bool)
    logs[P + 1] = True
    logs[P + 3:] = True
    lo, hi = pset.bounds()
    x = np.concatenate((pset.vector(), noise.vector()))

    tau_lo, tau_hi = gust_tau_floor(data), PROCESS_NOISE[1].bounds[1]

    def natural(u):
        x = np.where(logs, np.exp(np.where(logs, u, 0.0)), u)
        x[P + 1] = min(max(x[P + 1], tau_lo), tau_hi)      # exp(log(b)) may round past the bound b
        return x

    lo = np.concatenate((lo, [0.0, np.log(tau_lo), 0.0], np.full(4, -INF)))
    hi = np.concatenate((hi, [INF, np.log(tau_hi), INF], np.full(4, INF)))
    if measurement_floor > 0:
        lo[P + 3:] = np.log((measurement_floor * floor) ** 2)
    u = np.where(logs, np.log(np.where(logs, x, 1.0)), x)
    # at a bound within rounding: an output-error fit may end a last bit inside one (999.9999999999999
    # for a bound of 1000), where a step pushing out would be cut back to nothing, step after step
    edge = 1e-10 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)

    def evaluate(v, jacobian=True) -> Innovations | None:
        xv = natural(v)
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                out = innovations(model, pset, data, xv[:P], Noise.of(xv[P:]), jacobian=jacobian)
        except (DataError, np.linalg.LinAlgError, ValueError):
            return None
        return out if np.isfinite(out.cost) else None

    current = evaluate(u)
    if current is None:
        raise FitError("the filter cannot be run at the output-error solution")
    jacobians, evaluations, damping, converged = 1, 1, 0.0, False
    held = np.zeros(u.size, dtype=bool)             # the kinds of process noise not estimated
    held[P:P + 2] = "gusts" not in process_noise
    held[P + 2] = "moment" not in process_noise
    free = ~held
    message = f"Fisher scoring did not converge in {max_iterations} steps"
    for _ in range(max_iterations):
        d = np.where(logs, natural(u), 1.0)                    # dx/du
        g = d * current.gradient()
        F = current.information() * np.outer(d, d)
        free = ~held
        for _ in range(u.size):             # what stands at a bound stays there while the step pushes out
            if not free[P] or u[P] <= lo[P] and g[P] > 0:
                free[P + 1] = False                     # no gusts: their correlation time means nothing
            step = np.zeros(u.size)
            A = F[np.ix_(free, free)]
            step[free] = -information_inverse(A + damping * np.diag(np.diag(A)))[0] @ g[free]
            out = ((u + step < lo) & (u <= lo + edge) | (u + step > hi) & (u >= hi - edge)) & free
            if not out.any():
                break
            free &= ~out
        inv = information_inverse(F[np.ix_(free, free)])[0]
        sigma = np.full(u.size, INF)
        sigma[free] = np.sqrt(np.clip(np.diag(inv), 0.0, None))
        if damping == 0.0 and np.all(np.abs(step) <= step_tol * sigma):
            converged, message = True, f"the next step is below {step_tol:g} of every sigma"
            break
        if damping == 0.0 and -float(g @ step) < 2.0 * LIKELIHOOD_TOL:
            converged, message = True, f"the next step would gain less than {LIKELIHOOD_TOL:g} in log-likelihood"
            break
        step[logs] = np.clip(step[logs], -MAX_LOG_STEP, MAX_LOG_STEP)
        accepted = None
        for trial in _trials(u, step, lo, hi):
            nxt = evaluate(trial)
            evaluations += 1
            if nxt is not None and nxt.cost <= current.cost:
                accepted = trial, nxt
                break
        if accepted is not None:
            (u, current), damping = accepted, 0.0
            jacobians += 1
            continue
        damping = max(10.0 * damping, 1e-3)
        if damping > 1e6:
            message = "no step lowers the negative log-likelihood"
            break
    x = natural(u)
    return _result(model, data, pset, x, current, free, held, start, converged, jacobians, evaluations, message,
                   time.perf_counter() - t0)


def _result(model, data, pset, x, inn: Innovations, free, held, start, converged, jacobians, evaluations, message,
            seconds) -> FitResult:
    """The fit as a :class:`FitResult`.  The covariance holds the intensities at zero, where the
    bound holds them (their own sigma there is the information along them alone)."""
    names = pset.free_names
    P = len(names)
    noise = Noise.of(x[P:])
    F = inn.information()
    inv = np.zeros_like(F)
    sub, null, _ = information_inverse(F[np.ix_(free, free)])
    inv[np.ix_(free, free)] = sub
    for i in np.flatnonzero(~free & ~held):
        inv[i, i] = 1.0 / F[i, i] if F[i, i] > 0 else INF
    keep = list(range(P + 3))                            # the model's parameters and the process noise
    cov = inv[np.ix_(keep, keep)]
    null_full = np.zeros((x.size, null.shape[1]))
    null_full[free] = null
    null = null_full
    warnings = []
    if null.shape[1]:
        weak = np.abs(null[keep]).max(axis=1) > 0.3
        gone = [n for n, w in zip(names + PROCESS_NOISE_NAMES, weak) if w]
        if gone:
            warnings.append("the data do not identify: " + ", ".join(gone))
    out = ParameterSet(tuple(pset.entries) + tuple(
        ParameterSet.from_declarations(PROCESS_NOISE).entries)).with_values(
        dict(zip(names + PROCESS_NOISE_NAMES, x[:P + 3])),
        dict(zip(names + PROCESS_NOISE_NAMES, np.sqrt(np.clip(np.diag(cov), 0.0, None)))))
    lo, hi = pset.bounds()
    at_bound = [n for n, v, a, b in zip(names, x[:P], lo, hi) if np.isfinite(a) and abs(v - a) <= 1e-8 + 1e-5 * abs(a)
                or np.isfinite(b) and abs(v - b) <= 1e-8 + 1e-5 * abs(b)]
    if at_bound:
        warnings.append("at a bound: " + ", ".join(at_bound))
    e = inn.nu
    rms = np.sqrt(np.mean(e * e, axis=0))
    spread = data.spread
    with np.errstate(divide="ignore", invalid="ignore"):
        fitp = np.where(spread > 0, 100.0 * (1.0 - rms / spread), np.nan)
    r = np.sqrt(noise.measurement)
    channels = {c: ChannelStats(float(rms[i]), float(fitp[i]), float(r[i])) for i, c in enumerate(CHANNELS)}
    return FitResult(
        model=model, parameters=out, covariance=cov, covariance_coloured=cov, t=data.t, y=data.y,
        prediction=inn.predicted, channels=channels, converged=converged, jacobians=jacobians,
        evaluations=evaluations, cost=float(inn.cost), message=message, passes=1, weighting="ml",
        fit_seconds=seconds + start.fit_seconds, warnings=tuple(warnings), states=inn.states[:, :4].copy(),
        handoff=None, method="filter-error")

