"""Starting values from the data, so that no user has to guess numbers.

The coefficients come from an equation-error regression (Klein & Morelli,
ch. 5): the measured rates are differentiated after smoothing, the
accelerometers give the incidence angles through the force equations, and
the moment equations are then linear in the coefficients.  The initial state
comes from the first samples, then (linear models) from the least-squares
fit of the whole window with those coefficients: the outputs are affine in
the state, so that fit is one prediction.  Where the model holds an
instrument group's dynamics at known values, its measurements are unlagged
first (:func:`unlagged`); elsewhere the lag biases the coefficients' guesses,
which only have to lie in the output-error fit's basin.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..data import GROUPS, FlightData
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..model.rigid_body import AERO_PARAMETERS, STATE_NAMES
from ..prediction.paths import predict
from .noise import channel_sigmas


def _window(n: int) -> int:
    """Samples in the smoothing window of a record of ``n``: an eighth of it, odd, 5 to 31."""
    window = int(min(31, max(5, n // 8)))
    return window - (1 - window % 2)


def smooth_with_rates(y: np.ndarray, t: np.ndarray):
    n = t.size
    window = _window(n)
    if n <= window:
        return y, np.gradient(y, t, axis=0)
    return (ys := savgol(y, window, 3)), np.gradient(ys, t, axis=0)


@lru_cache(maxsize=16)
def _savgol_operator(window: int, order: int, deriv: int = 0):
    """Savitzky-Golay weights of the interior and of the two edges (mode ``interp``).

    The interior sample is the centre value (its ``deriv``-th derivative, per
    sample to that power) of the polynomial of degree ``order`` fitted to the
    window around it; each of the ``window // 2`` samples at an edge is that
    of the polynomial fitted to the first (last) window.  Returns the
    interior weights ``(window,)`` and the edge matrices ``(window // 2, window)``.
    """
    half = window // 2
    x = np.arange(window, dtype=float) - half
    fit = np.linalg.pinv(np.vander(x, order + 1))          # coefficients from the window, highest first

    def rows(at):   # the powers' deriv-th derivatives at ``at``: k! / (k - deriv)! at^(k - deriv)
        if deriv == 0:
            return np.vander(at, order + 1)
        k = np.arange(order, -1, -1)
        falling = np.array([math.perm(int(j), deriv) for j in k], dtype=float)   # 0 for k < deriv
        return falling * at[:, None] ** np.maximum(k - deriv, 0)

    centre = rows(np.zeros(1)) @ fit
    first = rows(x[:half]) @ fit
    last = rows(x[-half:]) @ fit
    return centre[0], first, last


def savgol(y: np.ndarray, window: int, order: int, deriv: int = 0, dt: float = 1.0) -> np.ndarray:
    """Savitzky-Golay smoothing (``deriv`` 0) or derivative along axis 0, samples ``dt``
    apart, as ``scipy.signal.savgol_filter`` (mode ``interp``) computes it, with the
    weights built once per window size."""
    w, first, last = _savgol_operator(window, order, deriv)
    half = window // 2
    out = np.empty_like(y, dtype=float)
    windows = np.lib.stride_tricks.sliding_window_view(y, window, axis=0)   # (n - 2 half, ..., window)
    out[half:-half] = windows @ w
    out[:half] = np.tensordot(first, y[:window], axes=1)
    out[-half:] = np.tensordot(last, y[-window:], axes=1)
    return out / dt ** deriv if deriv else out


UNLAG_ORDER = 4
"""Degree of the local polynomials whose derivatives undo the instruments' lag
(:func:`unlagged`): the rate of an unlagged signal needs the measurement's third
derivative, which a quartic lets vary within the window."""


def unlagged(model: Model, data: FlightData, params: ParameterSet, guessed: bool = False):
    """The measurements and their rates with the known instruments' lag undone.

    An instrument group whose dynamics the model holds at known values
    (neither its frequency nor its damping free; with ``guessed``, also one
    whose dynamics are free, at the values they start from) measures its inputs through
    ``z'' + 2 zeta wn z' + wn^2 z = wn^2 input``; solved for the input, with
    the measurement's derivatives from local quartics (Savitzky-Golay, the
    smoothing window), that gives the inputs the equations of motion relate.
    Near the instrument's frequency the lag is tens of degrees, and the
    equation-error guesses from the lagged rates are off by as much as the
    standard scheme's fit; unlagged, by a few percent (``benchmarks/README.md``, "Figures behind the constants").  The instruments' static
    stages (misalignment, scale, bias) and a delay commute with their
    dynamics and pass through.

    Returns
    -------
    tuple or None
        ``(u, du)``, both (N, 4), as :func:`smooth_with_rates` returns the smoothed
        measurements; None where no group's dynamics are known, or the
        record is too short for the quartics.
    """
    free = set(params.free_names)
    groups = [(g, e) for g in GROUPS if (e := model.dynamics(g)) is not None
              and (guessed or (e.wn not in free and e.zeta not in free))]
    window = _window(data.n)
    if not groups or data.n <= window or window < UNLAG_ORDER + 3:
        return None
    dt = float(np.median(np.diff(data.t)))
    d = [savgol(data.y, window, UNLAG_ORDER, k, dt) for k in range(4)]
    u, du = d[0].copy(), d[1].copy()
    values = params.values()
    for g, eff in groups:
        ch = list(GROUPS[g])
        u[:, ch] = eff.input_of(d[0][:, ch], d[1][:, ch], d[2][:, ch], values)
        du[:, ch] = eff.input_of(d[1][:, ch], d[2][:, ch], d[3][:, ch], values)
    return u, du


def equation_error(data: FlightData, params: ParameterSet, smoothed=None) -> dict[str, float]:
    """Coefficient guesses from a regression on the equations of motion.

    Returns only what the data determine: ``Cza`` from the force equations,
    then the free ones of ``Cma, Cmq, Cm0, Cn0`` from the moment equations.
    ``smoothed``: the measurements and their rates, if already smoothed.
    """
    veh = data.vehicle
    m, I, Ix, d, S = veh.mass, veh.inertia_lateral, veh.inertia_roll, veh.diameter, veh.ref_area
    ys, yd = smooth_with_rates(data.y, data.t) if smoothed is None else smoothed
    q, r, ay, az = ys.T
    qd, rd = yd[:, 0], yd[:, 1]
    V, qbar, p = data.V, data.qbar, data.p
    qS = qbar * S
    cy, cz = m * ay / qS, m * az / qS
    out: dict[str, float] = {}

    # force equations:  (1/Cza) [(V cz)' + p V cy] = V q + az ;  (1/Cza) [(V cy)' - p V cz] = -V r + ay
    dVcz = np.gradient(V * cz, data.t)
    dVcy = np.gradient(V * cy, data.t)
    reg = np.concatenate([dVcz + p * V * cy, dVcy - p * V * cz])
    lhs = np.concatenate([V * q + az, -V * r + ay])
    kappa = float(reg @ lhs / (reg @ reg)) if reg @ reg > 0 else 0.0
    lo, hi = params["Cza"].declaration.bounds if "Cza" in params else (-np.inf, np.inf)
    if kappa != 0 and lo < 1 / kappa < min(hi, 0):
        out["Cza"] = 1.0 / kappa
    cza = out.get("Cza", params["Cza"].value)
    alpha, beta = cz / cza, cy / cza

    # moment equations, ties Cnb = -Cma, Cnr = Cmq
    lq = (qd - (I - Ix) / I * p * r) * I / (qS * d)
    lr = (rd - (Ix - I) / I * p * q) * I / (qS * d)
    n = data.n
    zero, one = np.zeros(n), np.ones(n)
    columns = {
        "Cma": (alpha, -beta),
        "Cmq": (q * d / (2 * V), r * d / (2 * V)),
        "Cm0": (one, zero),
        "Cn0": (zero, one),
    }
    lhs = np.concatenate([lq, lr])
    unknown = []
    for name, (cq, cr) in columns.items():
        col = np.concatenate([cq, cr])
        if name in params and name in params.free_names:
            unknown.append((name, col))
        elif name in params:
            lhs = lhs - params[name].value * col
    if unknown:
        X = np.column_stack([c for _, c in unknown])
        coef, *_ = np.linalg.lstsq(X, lhs, rcond=None)
        for (name, _), value in zip(unknown, coef):
            lo, hi = params[name].declaration.bounds
            if np.isfinite(value) and lo < value < hi:
                out[name] = float(value)
    if "Cma" in out and out["Cma"] >= 0:   # a statically unstable guess diverges; keep the default
        del out["Cma"]
    return out


def initial_state(data: FlightData, params: ParameterSet, smoothed=None) -> dict[str, float]:
    """``v0, w0, q0, r0`` from the first samples (smoothed, or ``smoothed`` as given)."""
    veh = data.vehicle
    ys, _ = smooth_with_rates(data.y, data.t) if smoothed is None else smoothed
    q, r, ay, az = ys[0]
    qS = data.qbar[0] * veh.ref_area
    V = data.V[0]
    cy0 = params["Cy0"].value if "Cy0" in params else 0.0
    cz0 = params["Cz0"].value if "Cz0" in params else 0.0
    w = V * (veh.mass * az / qS - cz0) / params["Cza"].value
    v = V * (veh.mass * ay / qS - cy0) / params["Cyb"].value
    return {"v0": float(v), "w0": float(w), "q0": float(q), "r0": float(r)}


PEAK_RATIO = 30.0
"""How far above the spectrum's median the strongest peak of the rates must stand to be an oscillation."""

PADDING = 8
"""Zero padding of the rates' spectrum (times the record), so that the peak's frequency is read
between the record's own bins (then refined by a parabola through the three highest)."""


def _stiffest_cma() -> float:
    return next(p for p in AERO_PARAMETERS if p.name == "Cma").bounds[0]


def body_mode_band(data: FlightData) -> tuple[float, float]:
    """The band (Hz, non-rolling axes) where this vehicle's body modes can be in these conditions.

    Below: one cycle in the span (a slower swing is a trend, not an oscillation the
    span can measure).  Above: the weathercock frequency of the stiffest static moment
    the model admits (the lower bound of ``Cma``) at the span's highest dynamic
    pressure, ``sqrt(qbar S d |Cma| / I) / 2 pi``, plus the gyroscopic ``(Ix / I) |p| / 2 pi``,
    and never above the sampling's Nyquist frequency.  A structural vibration at tens of hertz
    or a drift of the rates lies outside it.

    Returns
    -------
    (lo, hi) : floats, Hz
    """
    veh = data.vehicle
    span = float(data.t[-1] - data.t[0])
    dt = float(np.median(np.diff(data.t)))
    stiff = float(np.max(data.qbar)) * veh.ref_area * veh.diameter * abs(_stiffest_cma()) / veh.inertia_lateral
    gyro = veh.inertia_roll / veh.inertia_lateral * float(np.max(np.abs(data.p)))
    hi = (math.sqrt(max(stiff, 0.0)) + gyro) / (2 * math.pi)
    return 1.0 / span, min(hi, 0.5 / dt)


def _nonrolling_peak(data: FlightData) -> float | None:
    """Signed frequency (Hz) of the strongest oscillation of ``q + i r`` in non-rolling axes,
    inside :func:`body_mode_band`; None where none stands out."""
    n = data.n
    if n < 16:
        return None
    t = data.t
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 1)
    grid = grid[grid <= t[-1] + 0.5 * dt]
    xi = np.interp(grid, t, data.y[:, 0]) + 1j * np.interp(grid, t, data.y[:, 1])
    x = (grid - grid.mean()) / max(np.ptp(grid), dt)
    xi = xi - xi.mean() - x * (x @ xi) / (x @ x)                 # mean and drift removed (body axes)
    p = np.interp(grid, t, data.p)
    roll = np.concatenate(([0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(grid))))
    xi = xi * np.exp(1j * roll)                                  # body axes roll at p: undo it
    m = xi.size
    spec = np.abs(np.fft.fft(xi * np.hanning(m), PADDING * m)) ** 2
    f = np.fft.fftfreq(PADDING * m, dt)
    lo, hi = body_mode_band(data)
    inside = (np.abs(f) >= lo) & (np.abs(f) <= hi)
    if not inside.any():
        return None
    k = int(np.argmax(np.where(inside, spec, -1.0)))
    if spec[k] < PEAK_RATIO * np.median(spec):
        return None
    a, b, c = np.log(np.maximum(spec[[k - 1, k, (k + 1) % spec.size]], 1e-300))
    shift = 0.5 * (a - c) / (a - 2 * b + c) if a - 2 * b + c < 0 else 0.0
    return float(f[k] + float(np.clip(shift, -0.5, 0.5)) * (f[1] - f[0]))


def dominant_frequency(data: FlightData) -> float | None:
    """Signed frequency (Hz) of the strongest oscillation of ``q + i r`` in body axes.

    The peak of the Hann-windowed spectrum of the complex rate, its mean and drift
    removed, taken in non-rolling axes (the rates turned back by the spin's angle
    ``integral p dt``) inside :func:`body_mode_band`, and read in body axes,
    ``f_body = f - mean(p) / 2 pi``.  None for fewer than 16 samples, or when no peak in the
    band stands out (below ``PEAK_RATIO`` times the spectrum's median: white noise peaks near
    ``log N`` times its mean).
    """
    f = _nonrolling_peak(data)
    return None if f is None else f - float(np.mean(data.p)) / (2 * np.pi)


def nonrolling_frequency(data: FlightData) -> float | None:
    """The weathercock frequency read from the spectrum (Hz): the strongest oscillation of
    ``q + i r`` in non-rolling axes inside :func:`body_mode_band` (:func:`dominant_frequency`),
    unsigned.  The fits' frequency start; the history's measured frequency fits the epicycle
    from it (:func:`estimator.windows.epicycle.epicycle`)."""
    f = _nonrolling_peak(data)
    return None if f is None else abs(f)


def frequency_guess(data: FlightData, params: ParameterSet) -> dict[str, float]:
    """``Cma`` from the dominant oscillation of the rates, a state at rest, and the pitch damping
    ``Cmq`` at its declared default.

    In body axes rolling at ``p`` the complex rate ``q + i r`` oscillates at
    ``f_body``; the vehicle's own (non-rolling) frequency is
    ``f = |f_body + p / 2 pi|`` (:func:`nonrolling_frequency`), and for a slender vehicle
    (``Ix << I``) ``qbar S d Cma / I = -(2 pi f)^2``.  Robust where the differentiated
    rates are swamped by vibration (equation error then fails, and its damping with it: a
    guess of ``Cmq`` tens of times the catalog's, kept beside this ``Cma``, damps the oscillation
    away before the first step and the fit collapses from here too).
    """
    f_nr = nonrolling_frequency(data)
    if f_nr is None or f_nr <= 1.0 / (data.n * float(np.median(np.diff(data.t)))):
        return {}
    veh = data.vehicle
    qSd = float(np.median(data.qbar)) * veh.ref_area * veh.diameter
    out = {"v0": 0.0, "w0": 0.0, "q0": float(data.y[0, 0]), "r0": float(data.y[0, 1])}
    cma = -((2 * np.pi * f_nr) ** 2) * veh.inertia_lateral / qSd
    lo, hi = params["Cma"].declaration.bounds if "Cma" in params else (-np.inf, np.inf)
    if lo < cma < hi:
        out["Cma"] = float(cma)
    if "Cmq" in params:
        out["Cmq"] = float(params["Cmq"].declaration.default)
    return out


def fitted_state(model: Model, data: FlightData, params: ParameterSet, free, weights=None) -> ParameterSet:
    """``params`` with the initial-state values among ``free`` that fit the data
    best, every other value as it is.

    For a linear model the outputs are affine in ``v0, w0, q0, r0`` (the
    instruments start in steady state, affine in the state too), so one
    prediction with the state's sensitivities gives the least-squares state
    exactly.  The first samples cannot: the instruments lag, and a local fit
    of a fast oscillation is biased.  A nonlinear model, or a prediction that
    fails or is not finite, keeps the values given.

    Parameters
    ----------
    model : Model
    data : FlightData
    params : ParameterSet
        Every value as the fit will start from it.
    free : collection of str
        The state names that may be replaced (free, and not given by the user).
    weights : mapping, optional
        The fit's explicit weights; default the noise floor (maximum likelihood).
    """
    states = [k for k in params.free_names if k in STATE_NAMES and k in free]
    if not model.linear or not states:
        return params
    only = params.free_only(states)
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            pred = predict(model, only, data, only.vector(), jacobian=True)
    except (ArithmeticError, ValueError, np.linalg.LinAlgError):
        return params
    inv = 1.0 / channel_sigmas(data.y, weights)
    r = ((data.y - pred.y) * inv).ravel()
    J = (pred.jac * inv[None, :, None]).reshape(-1, len(states))
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        return params
    step = np.linalg.lstsq(J, r, rcond=1e-10)[0]
    moved = {k: params[k].value + d for k, d in zip(only.free_names, step)}
    return params.with_values(params.clipped(moved))


def starting_values(model: Model, data: FlightData, params: ParameterSet,
                    weights=None, unlag: str | None = "known") -> ParameterSet:
    """Fill the free parameters whose values the user did not give with data-based guesses.

    Parameters
    ----------
    model : Model
    data : FlightData
    params : ParameterSet
        Current values; fixed parameters and those the user gave
        (:attr:`~estimator.model.parameters.Entry.given`) stay as they are.
    weights : mapping, optional
        The fit's explicit weights (default: maximum likelihood), for the
        initial state's least-squares fit (:func:`fitted_state`).
    unlag : {"known", "guessed", None}
        Undo the lag of the instruments whose dynamics are known, or of every
        instrument (free dynamics at their starting values), before the
        guesses (:func:`unlagged`); None leaves the measurements lagged.
    """
    free = set(params.free_names) - set(params.given_names)
    if unlag not in ("known", "guessed", None):
        raise ValueError(f"unlag must be 'known', 'guessed' or None, not {unlag!r}")
    smoothed = (unlag and unlagged(model, data, params, unlag == "guessed")) or smooth_with_rates(data.y, data.t)
    guesses = {k: v for k, v in equation_error(data, params, smoothed).items() if k in free}
    out = params.with_values(guesses)
    state = {k: v for k, v in initial_state(data, out, smoothed).items() if k in free}
    out = out.with_values({k: v for k, v in state.items() if np.isfinite(v)})
    return fitted_state(model, data, out, free, weights)
