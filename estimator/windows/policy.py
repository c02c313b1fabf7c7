"""The window policy: how each sliding window is fitted, from the window before.

Each window starts from the previous window's solution
(:func:`estimator.fitting.refit`, which slides the previous outputs and
Jacobian on; right after a model change, the previous values carried into the
new model's parameter set, :func:`warm_parameters`); when that does not
converge or fits much worse than the previous window, a fresh fit (data
guesses) is made and the better one kept.

With the recursive estimator a window after a fitted one is instead updated
recursively (:class:`~estimator.windows.recursive.RecursiveWindows`): only its
new samples are propagated, once.  A window that cannot be updated so (the
first, one after a model change or a gap, a model the recursion does not
take, an update the recursion declines) or whose misfit rises beyond
:data:`WARM_MISFIT_RATIO` times the previous window's is fitted exactly, and
the recursion starts again from that fit.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Mapping

import numpy as np

from ..data import FlightData
from ..errors import DataError, SpinfitError
from ..fitting.filter_error import METHODS, PROCESS_NOISE_KINDS, fit_filter_error, unknown_kinds
from ..fitting.noise import noise_floor
from ..fitting.output_error import fit, refit
from ..fitting.result import FitResult, misfit
from ..fitting.start import initial_state
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..model.rigid_body import STATE_NAMES
from ..prediction.filter import applies
from ..threads import single_blas_thread
from .recursive import RecursiveWindows


class Start(StrEnum):
    """How a window's fit started.

    Examples
    --------
    >>> from estimator import Model, WindowFitter, sliding_windows
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("long_flight.mcap")).flight_data(end=1.0)
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    >>> template = model.default_parameters().fixed("accel_wn", 400.0).fixed("accel_zeta", 0.7)
    >>> fitter = WindowFitter()
    >>> [fitter.fit(model, template, w).start for w in sliding_windows(data, 0.5, 0.25)]
    [<Start.COLD: 'cold'>, <Start.WARM: 'warm'>, <Start.WARM: 'warm'>]
    """

    WARM = "warm"
    """From the previous window's solution (:func:`estimator.fitting.refit`)."""
    COLD = "cold"
    """From data guesses (:func:`estimator.fitting.fit`)."""
    RECURSIVE = "recursive"
    """The previous window's linear models updated (:class:`~estimator.windows.recursive.RecursiveWindows`)."""


class Estimator(StrEnum):
    """Which estimator fits the windows.

    Examples
    --------
    >>> from estimator import Estimator
    >>> [e.value for e in Estimator]
    ['windows', 'recursive']
    >>> Estimator("recursive") is Estimator.RECURSIVE
    True
    """

    WINDOWS = "windows"
    """Every window fitted exactly."""
    RECURSIVE = "recursive"
    """Each window updated from the previous one where it can, exactly where it cannot."""


WARM_MISFIT_RATIO = 1.5
"""A warm start (or a recursive update) whose misfit exceeds this multiple of the previous
window's is abandoned."""

SLIDING_TOL = 1e-6
"""Relative tolerance of a warm window fit: a window's solution moves far less than its sigmas."""

SLIDING_STEP_TOL = 0.05
"""A window's fit ends when its next step is below this fraction of every sigma.

The batch fits stop at ``estimator.fitting.gauss_newton.STEP_TOL`` (0.01).  A window's
estimate moves by a fraction of a sigma from one window to the next, and an iteration error
of a twentieth of a sigma adds well under 1 % to the variance (``benchmarks/README.md``).
The test's last Jacobian step is spared in most windows late in a flight, where the Jacobian
bends (the test of the Jacobian's bend stays as tight)."""


def warm_parameters(template: ParameterSet, previous: ParameterSet, data: FlightData) -> ParameterSet:
    """``template`` with the free values of ``previous`` and the initial state guessed from ``data``.

    The status (free, fixed, tied, given) always comes from ``template``; the
    previous window's initial state belongs to its own first sample, so the
    state is taken from this window's first samples instead (but where the
    user gave it).
    """
    carried = {name: previous[name].value for name in template.free_names
               if name in previous and name not in STATE_NAMES}
    out = template.with_values(template.clipped(carried))
    free = set(out.free_names) - set(out.given_names)
    state = {k: v for k, v in initial_state(data, out).items() if k in free and np.isfinite(v)}
    return out.with_values(state)


def window_floor(data: FlightData) -> np.ndarray:
    """The channels' noise floors the misfit tests compare with, kept above zero."""
    return np.maximum(noise_floor(data.y), 1e-9 * data.spread + 1e-15)


@dataclass(frozen=True)
class WindowFit:
    """How one window was fitted.

    Attributes
    ----------
    result : FitResult
    start : Start
    fallback : str or None
        Why the preferred start (a recursive update, a warm start) was abandoned.
    misfit : float
        Mean over the channels of ``(residual rms / noise floor)^2``.
    notice : str or None
        News for the user that this window brought (said once per model): the model
        cannot be updated recursively.

    Examples
    --------
    >>> from estimator import Model, WindowFitter, sliding_windows
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("long_flight.mcap")).flight_data(end=1.0)
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    >>> template = model.default_parameters().fixed("accel_wn", 400.0).fixed("accel_zeta", 0.7)
    >>> first, second = (WindowFitter().fit(model, template, w) for w in sliding_windows(data, 0.5, 0.5))
    >>> first.start.value, first.fallback, first.result.converged, round(first.misfit, 1)
    ('cold', None, True, 1.2)
    """

    result: FitResult
    start: Start
    fallback: str | None
    misfit: float
    notice: str | None = None


class WindowFitter:
    """Fits windows one after the other, each from the one before (see module docstring).

    Parameters
    ----------
    estimator : Estimator or str
        ``"windows"`` (every window fitted exactly) or ``"recursive"``.
    weights : mapping, optional
        Explicit channel weights (default maximum likelihood).
    method : {"output-error", "filter-error"}
        With ``"filter-error"`` each window's output-error fit (warm or cold, as above) is the
        start of its filter-error fit (:func:`estimator.fitting.filter_error.fit_filter_error`),
        which is the window's result; the next window starts from the output-error fit. Every
        window is then fitted exactly (the recursion is output error's).
    process_noise : tuple of str
        With ``"filter-error"``: the kinds of process noise estimated
        (:data:`~estimator.fitting.filter_error.PROCESS_NOISE_KINDS`, both by default).

    Examples
    --------
    >>> from estimator import Model, WindowFitter, sliding_windows
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("long_flight.mcap")).flight_data(end=1.0)
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    >>> template = model.default_parameters().fixed("accel_wn", 400.0).fixed("accel_zeta", 0.7)
    >>> fitter = WindowFitter(estimator="recursive")
    >>> fits = [fitter.fit(model, template, w) for w in sliding_windows(data, 0.5, 0.25)]
    >>> [f.start.value for f in fits]
    ['cold', 'recursive', 'recursive']
    """

    def __init__(self, *, estimator: Estimator | str = Estimator.WINDOWS,
                 weights: Mapping[str, float] | None = None, method: str = "output-error",
                 process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS):
        try:
            self.estimator = Estimator(estimator)
        except ValueError:
            raise DataError(f"estimator {estimator!r}: expected one of "
                            f"{', '.join(e.value for e in Estimator)}") from None
        if method not in METHODS:
            raise DataError(f"method {method!r}: expected one of {', '.join(METHODS)}")
        if method == "filter-error" and self.estimator == Estimator.RECURSIVE:
            raise DataError("the recursive estimator updates output-error fits: with the filter-error "
                            "method every window is fitted exactly (estimator windows)")
        if method == "filter-error" and weights is not None:
            raise DataError("the filter-error method estimates the measurement noise: it takes no explicit weights")
        why = unknown_kinds(process_noise)
        if why:
            raise DataError(why)
        self.method = method
        self.process_noise = tuple(process_noise)
        self.weights = weights
        self.previous: WindowFit | None = None
        self._recursion: RecursiveWindows | None = None
        self._told: Model | None = None                     # the last model said not to recurse

    def wants_ahead(self, data: FlightData) -> bool:
        """Whether an update of ``data`` would take the samples that follow it: the recursion
        goes on, and its linear models stop short of ``data``'s last sample."""
        return self._recursion is not None and self._recursion.known_until < data.t[-1] - 1e-7

    @single_blas_thread
    def fit(self, model: Model, template: ParameterSet, data: FlightData,
            ahead: FlightData | None = None) -> WindowFit:
        """The window's fit: a recursive update or a warm start from the previous window if it
        can, else a fresh fit.

        Parameters
        ----------
        model : Model
        template : ParameterSet
            The model's parameter set: status, fixed and given values, starting values.
        data : FlightData
            The window.
        ahead : FlightData, optional
            Samples that follow the window, at hand already (the recursion propagates them
            with the window's new samples).

        Returns
        -------
        WindowFit
        """
        floor = window_floor(data)
        if self.method == "filter-error":
            return self._fit_filter_error(model, template, data, floor)
        prev = self.previous
        fallback = None
        recursion, self._recursion = self._recursion, None
        if recursion is not None and prev is not None and prev.result.model.effects == model.effects:
            updated = recursion.update(data, ahead)
            if updated is None:
                fallback = f"recursive update declined: {recursion.declined}"
            else:
                m = misfit(updated, floor)
                if m <= WARM_MISFIT_RATIO * prev.misfit:
                    self._recursion = recursion
                    return self._done(WindowFit(updated, Start.RECURSIVE, None, m))
                fallback = f"recursive update's misfit {m:.3g} against {prev.misfit:.3g} in the previous window"
        exact = self.fit_exact(model, template, data, floor)
        notice = None
        if self.estimator == Estimator.RECURSIVE:
            if RecursiveWindows.applies(exact.result):
                try:                 # the exact fit stands even if the recursion cannot start from it
                    self._recursion = RecursiveWindows(exact.result)
                except (SpinfitError, ValueError, ArithmeticError, np.linalg.LinAlgError):
                    self._recursion = None
            elif self._told != model:
                self._told = model
                notice = (f"the model {model} cannot be updated recursively (a nonlinear or delayed model, an "
                          "initial state held, or explicit weights): every window is fitted exactly")
        # a warm start abandoned too: that is the news
        return self._done(WindowFit(exact.result, exact.start, exact.fallback or fallback, exact.misfit, notice))

    def _fit_filter_error(self, model, template, data, floor) -> WindowFit:
        """The window's output-error fit, kept for the next window, then its filter-error fit on top;
        where the filter cannot be run from it the output-error fit stands, and says why."""
        why = applies(model, data)
        if why:
            raise DataError(why)
        exact = self._done(self.fit_exact(model, template, data, floor))
        try:
            result = fit_filter_error(exact.result, data, process_noise=self.process_noise)
        except (SpinfitError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            return WindowFit(exact.result, exact.start, f"filter error failed ({exc}): the output-error fit",
                             exact.misfit)
        return WindowFit(result, exact.start, exact.fallback, misfit(result, floor))

    def _done(self, out: WindowFit) -> WindowFit:
        self.previous = out
        return out

    def fit_exact(self, model: Model, template: ParameterSet, data: FlightData, floor) -> WindowFit:
        """The window fitted exactly: a warm start from the previous window if it can, else a fresh
        fit, the better kept; ``floor``: the channels' noise floors (:func:`window_floor`)."""
        tried = []
        fallback = None
        prev = self.previous
        if prev is not None:
            last = prev.result
            try:
                if last.model.effects == model.effects:
                    warm = refit(last, data, weights=self.weights, tol=SLIDING_TOL, step_tol=SLIDING_STEP_TOL)
                else:                                   # the model changed: the new one's parameter set
                    warm = fit(model, data, warm_parameters(template, last.parameters, data), guess=False,
                               weights=self.weights)
                m = misfit(warm, floor)
                if warm.converged and m <= WARM_MISFIT_RATIO * prev.misfit:
                    return WindowFit(warm, Start.WARM, None, m)
                fallback = ("did not converge" if not warm.converged else
                            f"misfit {m:.3g} against {prev.misfit:.3g} in the previous window")
                tried.append((warm.converged, -m, Start.WARM, warm))
            except (SpinfitError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                fallback = f"{type(exc).__name__}: {exc}"
        try:
            cold = fit(model, data, template, weights=self.weights)
        except (SpinfitError, ValueError, ArithmeticError, np.linalg.LinAlgError):
            if not tried:
                raise
        else:
            tried.append((cold.converged, -misfit(cold, floor), Start.COLD, cold))
        converged, neg_m, start, best = max(tried, key=lambda x: (x[0], x[1]))
        return WindowFit(best, start, fallback if start == Start.COLD else None, -neg_m)


def sliding_windows(data: FlightData, window: float, step: float):
    """The windows of ``data`` on the service's grid: ``[t0 + k step, t0 + k step + window)``,
    ``t0`` the first sample, every one the data complete (up to one and a half sample
    intervals past the last sample, as a stream that has ended).

    Parameters
    ----------
    data : FlightData
    window, step : float
        Window length and spacing (s).

    Yields
    ------
    FlightData
        Each window's samples (views of ``data``'s), at least two.

    Examples
    --------
    >>> from estimator import sliding_windows
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("table1.mcap")).flight_data()
    >>> [round(float(w.t[0]), 3) for w in sliding_windows(data, 0.05, 0.02)]
    [0.0, 0.02, 0.04]
    """
    if not (window > 0 and step > 0):
        raise DataError(f"window {window} s and step {step} s must be positive")
    t0 = float(data.t[0])
    last = float(data.t[-1]) + 1.5 * float(np.median(np.diff(data.t)))
    tol = 1e-7
    for k in range(int(np.floor((last - t0 - window + tol) / step)) + 1):
        a = t0 + k * step - tol
        i, j = (int(v) for v in np.searchsorted(data.t, (a, a + window)))
        if j - i >= 2:
            yield data.samples(i, j)
