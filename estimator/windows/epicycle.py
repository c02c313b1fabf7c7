"""The weathercock frequency measured in the rates, by fitting the two arms of the epicycle.

In non-rolling axes (the body rates turned back by the spin's angle ``phi = integral p dt``)
the complex rate ``xi = (q + i r) exp(i phi)`` of a spinning vehicle is the sum of two
rotating arms, the nutation and the precession (the tricyclic motion of exterior ballistics),
plus the trim, which is fixed in body axes and so turns at the spin rate::

    xi(t) = a1 exp(s1 t + i (g(t) + W k(t))) + a2 exp(s2 t + i (g(t) - W k(t)))
            + (c0 + c1 t) exp(i phi(t))

The arms' frequencies are ``w_g +- W`` (``w_g = Ix p / 2 I``, the gyroscopic term, and
``g = integral w_g dt``), so their product is ``-w_alpha^2``: the non-rolling weathercock
frequency ``f = sqrt(W^2 - w_g^2) / 2 pi``, what ``sqrt(-M_alpha) / 2 pi`` predicts.  Over
a window the dynamic pressure falls, and the stiffness with it, so the phase advances as
``W k(t)`` with ``k = integral sqrt(qbar / mean qbar) dt`` (centred): the frequency read is
the one at the window's mean dynamic pressure, like the fitted ``f_alpha``.

``W`` and the arms' decay rates ``s1, s2`` are fitted by nonlinear least squares, the
complex amplitudes ``a1, a2, c0, c1`` solved linearly inside (variable projection).  Within a
spectrum's resolution (one over the window's length) the two arms, the trim turning at the
spin rate and the fall of the frequency blur into one peak, which a swing of one or two cycles
fills; the fit separates them, and takes a planar swing (both arms equal) as well as a
circular one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.optimize import least_squares

from ..data import FlightData
from ..fitting.start import body_mode_band, nonrolling_frequency
from ..threads import single_blas_thread

SCAN = 48
"""Frequencies across the band of the body modes at which the undamped epicycle is tried first."""

STARTS = 2
"""The deepest valleys of that scan the fit starts from, beside the spectrum's peak."""

MAX_DECAY_PER_SPAN = 10.0
"""Bound on each arm's decay or growth rate, ``|s| <= MAX_DECAY_PER_SPAN / span`` (1/s)."""


@dataclass(frozen=True)
class Epicycle:
    """The two arms fitted to a window's rates in non-rolling axes.

    Attributes
    ----------
    hz : float
        The non-rolling weathercock frequency, ``sqrt(W^2 - w_g^2) / 2 pi`` (Hz).
    arm_hz : (float, float)
        The nutation and precession frequencies at the window's middle, ``(w_g +- W) / 2 pi`` (Hz).
    decay : (float, float)
        The arms' rates ``s1, s2`` (1/s; negative: decaying).
    amplitude : (float, float)
        The arms' amplitudes at the window's middle (rad/s).
    rms : float
        The rms of what the epicycle leaves in ``|xi|`` (rad/s).
    """

    hz: float
    arm_hz: tuple[float, float]
    decay: tuple[float, float]
    amplitude: tuple[float, float]
    rms: float


@single_blas_thread
def epicycle(data: FlightData) -> Epicycle | None:
    """Fit the epicycle to ``data``'s rates (see the module docstring).

    The oscillation must first stand out in the spectrum of the rates inside the band of the
    body modes (:func:`~estimator.fitting.start.nonrolling_frequency`); the fit starts from that
    peak and from the :data:`STARTS` deepest valleys of a scan of the undamped epicycle over
    :data:`SCAN` frequencies across the band, and keeps the best.

    Parameters
    ----------
    data : FlightData
        The window.

    Returns
    -------
    Epicycle or None
        None where no oscillation stands out.

    Examples
    --------
    >>> from estimator.windows.epicycle import epicycle
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> e = epicycle(read_recording(bundled("long_flight.mcap")).flight_data(end=0.5))
    >>> round(e.hz, 2), [round(f, 2) for f in e.arm_hz]     # the truth: sqrt(-M_alpha) / 2 pi = 6.94 Hz
    (6.95, [7.14, -6.77])
    """
    peak = nonrolling_frequency(data)
    if peak is None:
        return None
    t = data.t
    middle = 0.5 * (t[0] + t[-1])
    s = t - middle
    span = float(t[-1] - t[0])
    veh = data.vehicle
    roll = cumulative_trapezoid(data.p, t, initial=0.0)
    spin = np.exp(1j * roll)
    xi = (data.y[:, 0] + 1j * data.y[:, 1]) * spin
    g = cumulative_trapezoid(veh.inertia_roll * data.p / (2 * veh.inertia_lateral), t, initial=0.0)
    g = g - np.interp(middle, t, g)
    qbar = np.maximum(data.qbar, 0.0)
    mean_qbar = float(np.mean(qbar))
    k = cumulative_trapezoid(np.sqrt(qbar / mean_qbar), t, initial=0.0) if mean_qbar > 0 else s
    k = k - np.interp(middle, t, k)

    trim = np.stack([spin, s / span * spin], axis=1)

    def basis(x):
        W, s1, s2 = x
        return np.column_stack([np.exp(s1 * s + 1j * (g + W * k)), np.exp(s2 * s + 1j * (g - W * k)), trim])

    def amplitudes(B):
        return np.linalg.lstsq(B.conj().T @ B, B.conj().T @ xi, rcond=None)[0]

    def residual(x):
        B = basis(x)
        r = xi - B @ amplitudes(B)
        return np.concatenate((r.real, r.imag))

    lo, hi = body_mode_band(data)
    rate = MAX_DECAY_PER_SPAN / span
    bounds = ([np.pi * lo, -rate, -rate], [2 * np.pi * hi, rate, rate])
    grid = 2 * np.pi * np.geomspace(0.5 * lo, hi, SCAN)
    scan = np.array([float(r @ r) for r in (residual((W, 0.0, 0.0)) for W in grid)])
    valleys = [i for i in range(SCAN) if scan[i] <= scan[max(i - 1, 0)] and scan[i] <= scan[min(i + 1, SCAN - 1)]]
    starts = [2 * np.pi * peak] + [grid[i] for i in sorted(valleys, key=lambda i: scan[i])[:STARTS]]
    best = None
    for W0 in starts:
        W0 = float(np.clip(W0, bounds[0][0] * 1.0001, bounds[1][0] * 0.9999))
        sol = least_squares(residual, [W0, 0.0, 0.0], bounds=bounds)
        if best is None or sol.cost < best.cost:
            best = sol
    W, s1, s2 = (float(v) for v in best.x)
    wg = float(veh.inertia_roll * np.interp(middle, t, data.p) / (2 * veh.inertia_lateral))
    a = amplitudes(basis(best.x))
    return Epicycle(hz=float(np.sqrt(max(W * W - wg * wg, 0.0)) / (2 * np.pi)),
                    arm_hz=((wg + W) / (2 * np.pi), (wg - W) / (2 * np.pi)), decay=(s1, s2),
                    amplitude=(float(abs(a[0])), float(abs(a[1]))),
                    rms=float(np.sqrt(2 * best.cost / data.n)))


def measured_frequency(data: FlightData) -> float | None:
    """The non-rolling weathercock frequency measured in ``data``'s rates (Hz): :func:`epicycle`'s."""
    e = epicycle(data)
    return None if e is None else e.hz


__all__ = ["Epicycle", "epicycle", "measured_frequency"]
