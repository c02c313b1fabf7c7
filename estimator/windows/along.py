"""The coefficients over a whole flight: every window fitted, each from the one before.

A recording is not real time: every window of the grid is fitted (nothing is
skipped), warm-started along the flight by :class:`~estimator.windows.WindowFitter`.
Each window reports its conditions (Mach number from the standard atmosphere at the
density ``2 qbar / V^2``), the fitted parameters with their sigmas, what the data
identify whatever the vehicle's inertia (``M_alpha = qbar S d Cma / I``, ``M_q``,
``Z_alpha``, the weathercock mode's net decay rate, the weathercock frequency
``f_alpha = sqrt(-M_alpha) / 2 pi``), the
frequency measured in the rates (:func:`~estimator.fitting.start.nonrolling_frequency`)
and what is wrong with it (:func:`plausibility`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..atmosphere import mach
from ..data import FlightData
from ..errors import DataError, SpinfitError
from ..fitting.filter_error import PROCESS_NOISE_KINDS
from ..fitting.result import FitResult
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..model.rigid_body import STATE_NAMES
from .epicycle import measured_frequency
from .policy import WindowFitter, sliding_windows

FREQUENCY_MISMATCH = 0.15
"""A window whose fitted ``f_alpha`` is further than this fraction from the measured frequency
warns: its static moment does not make the oscillation the rates show."""

UNDAMPED_SIGMAS = 2.0
"""A mode whose net decay rate is within this many of its sigmas of zero keeps its amplitude:
neither damped nor growing (dimensionless)."""

DAMPING = ("Cmq", "Cnr")
TRIM = ("Cy0", "Cz0", "Cm0", "Cn0")

CAVEATS = ("coloured sigmas approximate",)
"""Fit warnings that qualify a number rather than say something is wrong: kept as notes."""


@dataclass(frozen=True)
class HistoryWindow:
    """One window of a flight's history.

    Attributes
    ----------
    start, end : float
        The window's first and last sample times (s).
    mach, qbar, V, p : float
        Mean Mach number, dynamic pressure (Pa), speed (m/s), spin rate (rad/s).
    parameters : dict
        Free parameter -> ``(value, sigma, coloured sigma)``.
    derivatives : dict
        ``M_alpha`` (1/s^2), ``M_q`` (1/s), ``Z_alpha`` (m/s^2 per rad) and ``decay`` (1/s,
        :func:`mode_decay`), each ``(value, sigma)``.
    f_alpha_hz : float or None
        ``sqrt(-M_alpha) / 2 pi``; None for a static moment that is not stable.
    f_measured_hz : float or None
        The rates' dominant oscillation in non-rolling axes, in the band of the body modes.
    converged : bool
    warnings : tuple of str
        What is wrong in this window (empty: nothing).
    notes : tuple of str
        Caveats that are not faults (approximate coloured sigmas).
    start_kind : str
        ``"warm"`` or ``"cold"``.
    seconds : float
        Wall time of the window's fit.

    Examples
    --------
    >>> from estimator import HistoryWindow
    >>> w = HistoryWindow(start=0.0, end=0.5, mach=1.8, qbar=3.2e5, V=610.0, p=100.0,
    ...                   parameters={"Cma": (-12.0, 0.1, float("nan"))},
    ...                   derivatives={"M_alpha": (-900.0, 7.5)}, f_alpha_hz=4.8,
    ...                   f_measured_hz=None, converged=True)
    >>> d = w.to_dict()
    >>> d["parameters"]["Cma"], d["f_measured_hz"], d["warnings"]
    ({'value': -12.0, 'sigma': 0.1, 'sigma_coloured': None}, None, [])
    """

    start: float
    end: float
    mach: float
    qbar: float
    V: float
    p: float
    parameters: dict
    derivatives: dict
    f_alpha_hz: float | None
    f_measured_hz: float | None
    converged: bool
    warnings: tuple = field(default=())
    notes: tuple = field(default=())
    start_kind: str = "cold"
    seconds: float = 0.0

    def to_dict(self) -> dict:
        """The window as ``spinfit history --json`` prints it (non-finite numbers as None)."""
        return {"start": self.start, "end": self.end, "mach": self.mach, "qbar": self.qbar, "V": self.V,
                "p": self.p,
                "parameters": {k: {"value": v, "sigma": _num(s), "sigma_coloured": _num(c)}
                               for k, (v, s, c) in self.parameters.items()},
                "derivatives": {k: {"value": _num(v), "sigma": _num(s)} for k, (v, s) in self.derivatives.items()},
                "f_alpha_hz": _num(self.f_alpha_hz), "f_measured_hz": _num(self.f_measured_hz),
                "converged": self.converged, "warnings": list(self.warnings), "notes": list(self.notes),
                "start_kind": self.start_kind, "seconds": self.seconds}


def _num(x):
    return None if x is None or not math.isfinite(x) else float(x)


def derivatives(result: FitResult, data: FlightData) -> dict:
    """The dimensional derivatives at the span's mean conditions, with sigmas.

    ``M_alpha = qbar S d Cma / I``, ``M_q = qbar S d^2 Cmq / (2 V I)``,
    ``Z_alpha = qbar S Cza / m``: what the data identify whatever the vehicle constants.
    """
    out = {}
    for name, (what, k) in _scales(data).items():
        if name in result.parameters:
            s = result.sigma(name)
            out[what] = (k * result.value(name), None if s is None else abs(k) * s)
    decay = mode_decay(result, data)
    if decay is not None:
        out["decay"] = decay
    return out


def _scales(data: FlightData) -> dict:
    """Coefficient -> (dimensional derivative, its factor) at the span's mean conditions."""
    veh = data.vehicle
    qbar, V = float(np.mean(data.qbar)), float(np.mean(data.V))
    return {"Cma": ("M_alpha", qbar * veh.ref_area * veh.diameter / veh.inertia_lateral),
            "Cmq": ("M_q", qbar * veh.ref_area * veh.diameter ** 2 / (2 * V * veh.inertia_lateral)),
            "Cza": ("Z_alpha", qbar * veh.ref_area / veh.mass)}


def mode_decay(result: FitResult, data: FlightData) -> tuple[float, float | None] | None:
    """The weathercock mode's net decay rate at the span's mean conditions, with its sigma.

    ``-(M_q + Z_alpha / V) / 2`` (1/s; positive: the oscillation dies away, as
    ``exp(-decay t)``): half the trace of the pitch plane's ``[alpha, q]`` system, the mean
    decay rate of the epicycle's two arms whatever the spin.  The lift's share, ``-Z_alpha / (2 V)``,
    is held by the accelerometers; ``M_q`` makes up the rest, so a damping derivative fitted
    positive may still leave the mode damped, and one that only cancels the lift's share says
    that the motion keeps its amplitude: a sustained oscillation, which no window fit can split
    into damping and what feeds it.  The sigma is that of the fit's covariance of ``Cmq`` and
    ``Cza``.

    Parameters
    ----------
    result : FitResult
    data : FlightData

    Returns
    -------
    (float, float or None) or None
        None where the model has no ``Cmq`` or ``Cza``.
    """
    if "Cmq" not in result.parameters or "Cza" not in result.parameters:
        return None
    scale, V = _scales(data), float(np.mean(data.V))
    k = {"Cmq": -0.5 * scale["Cmq"][1], "Cza": -0.5 * scale["Cza"][1] / V}      # -(M_q + Z_alpha / V) / 2
    value = sum(k[n] * result.value(n) for n in k)
    free = result.free_names
    at = [free.index(n) for n in k if n in free]
    g = np.array([k[n] for n in k if n in free])
    if not at:
        return value, 0.0
    cov = result.covariance[np.ix_(at, at)]
    var = float(g @ cov @ g)
    return value, math.sqrt(var) if math.isfinite(var) and var >= 0 else None


def plausibility(result: FitResult, f_alpha: float | None, f_measured: float | None,
                 decay: tuple[float, float | None] | None = None) -> list[str]:
    """What is physically wrong with a window's aerodynamic parameters.

    A damping derivative or a trim coefficient at its bound (the data did not hold it:
    the fit ran into the limit), a positive damping derivative, a
    static moment that is not stable, and a static moment whose frequency ``f_alpha`` is
    further than :data:`FREQUENCY_MISMATCH` from the measured one.  A damping derivative's
    warning says what the mode's net decay is, where it is given: the motion grows only where
    that is negative, and where it is within :data:`UNDAMPED_SIGMAS` sigma of zero the
    oscillation keeps its amplitude: the window cannot tell the vehicle's damping from what
    sustains the motion.

    Parameters
    ----------
    result : FitResult
    f_alpha : float or None
        ``sqrt(-M_alpha) / 2 pi`` (Hz).
    f_measured : float or None
        The rates' measured frequency (Hz).
    decay : (float, float or None), optional
        The weathercock mode's net decay rate and its sigma (1/s, :func:`mode_decay`).

    Returns
    -------
    list of str
    """
    out = []
    if decay is not None:
        d, s = decay
        sustained = abs(d) <= UNDAMPED_SIGMAS * (s or 0.0)
        net = (f"the weathercock mode's net decay -(M_q + Z_alpha/V)/2 is {d:+.3g}"
               + (f" ± {s:.2g}" if s is not None else "") + " 1/s"
               + (": the oscillation keeps its amplitude, and the window cannot tell its damping from what "
                  "sustains it" if sustained else ""))
    free = set(result.free_names)
    for n in DAMPING + TRIM:
        if n in free:
            lo, hi = result.parameters[n].declaration.bounds
            v = result.value(n)
            if abs(v - lo) <= 1e-6 * max(1.0, abs(lo)) or abs(v - hi) <= 1e-6 * max(1.0, abs(hi)):
                what = "damping derivative" if n in DAMPING else "trim coefficient"
                text = (f"{what} {n} = {v:.4g} at its bound: the data do not hold it (fix it, or add the "
                        "effect that explains the motion)")
                out.append(text + (f"; {net}" if n in DAMPING and decay is not None else ""))
            elif n in DAMPING and v > 0:
                if decay is None:
                    out.append(f"damping derivative {n} = {v:.4g} > 0: the motion would grow")
                else:
                    out.append(f"damping derivative {n} = {v:.4g} > 0: "
                               + ("the motion would grow; " if d < 0 and not sustained else "") + net)
    if "Cma" in free and result.value("Cma") >= 0:
        out.append(f"Cma = {result.value('Cma'):.4g}: not statically stable")
    if f_alpha is not None and f_measured is not None and \
            abs(f_alpha - f_measured) > FREQUENCY_MISMATCH * f_measured:
        out.append(f"the static moment's frequency f_alpha = {f_alpha:.3g} Hz is {100 * (f_alpha / f_measured - 1):+.0f} % "
                   f"from the measured {f_measured:.3g} Hz")
    return out


def summarise(result: FitResult, data: FlightData, start_kind: str = "cold", seconds: float = 0.0) -> HistoryWindow:
    """A fitted window as a :class:`HistoryWindow`.

    Parameters
    ----------
    result : FitResult
        The window's fit.
    data : FlightData
        The window.
    start_kind : str
        How the fit started.
    seconds : float
        Its wall time.

    Returns
    -------
    HistoryWindow
    """
    V, qbar = float(np.mean(data.V)), float(np.mean(data.qbar))
    try:
        m = float(mach(V, qbar)[0])
    except DataError:
        m = float("nan")
    params = {n: (result.value(n), result.sigma(n), result.sigma_coloured(n))
              for n in result.free_names if n not in STATE_NAMES}
    deriv = derivatives(result, data)
    Ma = deriv.get("M_alpha", (None, None))[0]
    f_alpha = math.sqrt(-Ma) / (2 * math.pi) if Ma is not None and Ma < 0 else None
    f_meas = measured_frequency(data)
    faults = [w for w in result.warnings if not w.startswith(CAVEATS)]
    notes = [w for w in result.warnings if w.startswith(CAVEATS)]
    if not result.converged:
        faults.insert(0, f"not converged: {result.message}")
    faults += [w for w in plausibility(result, f_alpha, f_meas, deriv.get("decay")) if w not in faults]
    return HistoryWindow(float(data.t[0]), float(data.t[-1]), m, qbar, V, float(np.mean(data.p)), params, deriv,
                         f_alpha, f_meas, result.converged, tuple(faults), tuple(notes), start_kind, seconds)


def lengthened(data: FlightData, w: FlightData, cycles: float) -> FlightData:
    """The window ``w`` of ``data``, lengthened to hold ``cycles`` cycles of the frequency measured
    in it: centred where ``w`` is, moved inside ``data`` where it would run past an end, never
    shorter than ``w``.  The frequency is measured again in the lengthened window and the length
    set once more from it (a swing of one cycle reads its frequency roughly).  A window with no
    measured frequency, or long enough, is ``w``."""
    span = float(w.t[-1] - w.t[0])
    middle = 0.5 * float(w.t[0] + w.t[-1])
    first, last = float(data.t[0]), float(data.t[-1])
    here = tuple(int(v) for v in np.searchsorted(data.t, (w.t[0], w.t[-1])))
    here = (here[0], here[1] + 1)
    out = w
    for _ in range(2):
        f = measured_frequency(out)
        if f is None or f <= 0:
            return out
        length = min(max(span, cycles / f), last - first)
        a = min(max(middle - 0.5 * length, first), last - length)
        there = (int(np.searchsorted(data.t, a - 1e-9, side="left")),
                 int(np.searchsorted(data.t, a + length + 1e-9, side="right")))
        if length <= span or there == here:
            return out
        here, out = there, data.samples(*there)
    return out


def coast_windows(data: FlightData, window: float, step: float, cycles: float | None = None):
    """The windows :func:`history` fits: :func:`~estimator.windows.sliding_windows`, each
    :func:`lengthened` to hold ``cycles`` cycles where given.

    Parameters
    ----------
    data : FlightData
    window, step : float
        The grid's window length and spacing (s).
    cycles : float, optional
        The fewest cycles of the measured oscillation a window holds.

    Yields
    ------
    FlightData
    """
    if cycles is not None and not cycles > 0:
        raise DataError(f"cycles {cycles} must be positive")
    for w in sliding_windows(data, window, step):
        yield w if cycles is None else lengthened(data, w, cycles)


def history(model: Model, template: ParameterSet, data: FlightData, window: float, step: float, *,
            part: tuple[int, int] | None = None, method: str = "output-error",
            process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS, cycles: float | None = None) -> list[HistoryWindow]:
    """Fit every window of ``data``, each from the one before.

    Parameters
    ----------
    model : Model
    template : ParameterSet
        The model's parameter set: status, fixed and given values.
    data : FlightData
    window, step : float
        Window length and spacing (s): :func:`~estimator.windows.sliding_windows`.
    part : (int, int), optional
        Only the windows ``part[0]`` to ``part[1] - 1`` of the grid (the first of them
        fitted cold): how a caller shares a flight among processes.
    method : {"output-error", "filter-error"}
        The estimation method of every window (:class:`~estimator.windows.policy.WindowFitter`).
    process_noise : tuple of str
        With ``"filter-error"``: the kinds of process noise estimated (both by default).
    cycles : float, optional
        Lengthen each window to hold this many cycles of the oscillation measured in it
        (:func:`coast_windows`); default: every window ``window`` long.

    Returns
    -------
    list of HistoryWindow

    Examples
    --------
    >>> from estimator import Model, history
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("long_flight.mcap")).flight_data(end=1.5)
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    >>> template = model.default_parameters().fixed("accel_wn", 400.0).fixed("accel_zeta", 0.7)
    >>> windows = history(model, template, data, 0.5, 0.5)
    >>> [(round(w.start, 2), w.start_kind, w.warnings) for w in windows]
    [(0.0, 'cold', ()), (0.5, 'warm', ()), (1.0, 'warm', ())]
    >>> w = windows[0]
    >>> abs(w.f_alpha_hz / w.f_measured_hz - 1) < 0.05, round(w.mach, 2)
    (True, 1.79)
    """
    if cycles is not None and not cycles > 0:
        raise DataError(f"cycles {cycles} must be positive")
    grid = list(sliding_windows(data, window, step))
    a, b = part if part is not None else (0, len(grid))
    fitter = WindowFitter(method=method, process_noise=process_noise)
    out = []
    for w in grid[a:b]:
        t0 = time.perf_counter()
        w = w if cycles is None else lengthened(data, w, cycles)
        try:
            fitted = fitter.fit(model, template, w)
        except (SpinfitError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            fitter = WindowFitter(method=method, process_noise=process_noise)      # the next window starts afresh
            V, qbar = float(np.mean(w.V)), float(np.mean(w.qbar))
            out.append(HistoryWindow(float(w.t[0]), float(w.t[-1]), float("nan"), qbar, V, float(np.mean(w.p)),
                                     {}, {}, None, measured_frequency(w), False,
                                     (f"not fitted: {type(exc).__name__}: {exc}",), (), "cold",
                                     time.perf_counter() - t0))
            continue
        out.append(summarise(fitted.result, w, fitted.start.value, time.perf_counter() - t0))
    return out


def windows_in(data: FlightData, window: float, step: float) -> int:
    """How many windows :func:`history` fits on ``data``."""
    return sum(1 for _ in sliding_windows(data, window, step))


__all__ = ["HistoryWindow", "history", "coast_windows", "lengthened", "summarise", "plausibility", "derivatives", "windows_in",
           "mode_decay", "FREQUENCY_MISMATCH", "UNDAMPED_SIGMAS"]
