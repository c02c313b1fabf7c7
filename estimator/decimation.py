"""Decimation of the measurements with an anti-alias low-pass near the new Nyquist frequency.

The filter-error method estimates each channel's measurement-noise variance
beside the process noise, and tells the two apart by their spectra: the
measurement noise is white at the sampling rate, the process noise is shaped
by the vehicle's dynamics.  A log sampled far faster than the motion needs
(hundreds of hertz for a pitch oscillation of a few) is slow to filter, and
its noise is often not white at the logged rate (the sensor's own filter rolls
it off well below the logged Nyquist frequency).  Decimating it by ``N``
brings the rate down; the anti-alias low-pass before it, cut at
``band`` times the new Nyquist frequency ``fs / (2 N)``, keeps the noise
nearly white at the new rate: flat up to ``band`` of the new band, rolled
off only above.  A cut far below the new Nyquist frequency (a fifth of the
new rate, say) leaves noise that is smooth from one sample to the next:
the filter-error fit then takes it for process noise and drives the
measurement-noise variances towards zero.

The low-pass is a Butterworth filter of order :data:`ORDER` run forwards
and backwards (zero phase: no delay enters the instruments' dynamics), so
its amplitude response is ``1 / (1 + (f / f_c)^(2 ORDER))``: a vibration at
``1.4 f_c`` is attenuated by about 47 dB, the noise at the new Nyquist
frequency (``1.25 f_c`` for the default band) by 31 dB.  Only the measurements are
filtered; the flight conditions (speed, dynamic pressure, spin rate) are
smooth and are kept at the retained samples.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfiltfilt

from .data import FlightData
from .errors import DataError

BAND = 0.8
"""Default anti-alias cut-off as a fraction of the new Nyquist frequency (dimensionless, in (0, 1))."""

ORDER = 8
"""Order of the Butterworth anti-alias low-pass (run twice: zero phase)."""


def cutoff(rate: float, every: int, band: float = BAND) -> float:
    """The anti-alias cut-off (Hz) for keeping every ``every``-th sample of data at ``rate`` (Hz).

    Examples
    --------
    >>> from estimator.decimation import cutoff
    >>> round(cutoff(819.2, 8), 2)         # 0.8 of the new Nyquist frequency, 51.2 Hz
    40.96
    """
    return band * 0.5 * rate / every


def decimate(t: np.ndarray, y: np.ndarray, every: int, band: float = BAND) -> tuple[np.ndarray, np.ndarray]:
    """Low-pass ``y`` (zero phase, cut at ``band`` of the new Nyquist frequency) and keep every
    ``every``-th sample.

    Parameters
    ----------
    t : ndarray (N,)
        Sample times (s), uniform to within the jitter of a logger: the rate is the median's.
    y : ndarray (N, C)
        The measurements.
    every : int
        The decimation factor ``N`` (at least 1; 1 returns the data as they are).
    band : float
        The cut-off as a fraction of the new Nyquist frequency, in (0, 1).

    Returns
    -------
    t, y : ndarray
        The retained samples, the first one kept.

    Raises
    ------
    DataError
        A factor below 1, a band outside (0, 1), or too few samples for the filter.

    Examples
    --------
    >>> import numpy as np
    >>> from estimator.decimation import decimate
    >>> t = np.arange(8000) / 800.0
    >>> rng = np.random.default_rng(1)
    >>> slow = np.sin(2 * np.pi * 2.0 * t)                  # the motion, 2 Hz
    >>> vibration = 0.5 * np.sin(2 * np.pi * 28.0 * t)      # above the new band
    >>> y = np.column_stack([slow + vibration + 0.01 * rng.normal(size=t.size)])
    >>> td, yd = decimate(t, y, 16)                         # 50 Hz, cut at 20 Hz
    >>> float(1 / (td[1] - td[0])), td.size
    (50.0, 500)
    >>> bool(np.abs(yd[20:-20, 0] - slow[::16][20:-20]).max() < 0.01)   # the vibration gone
    True
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if int(every) != every or every < 1:
        raise DataError(f"decimation factor {every}: expected a whole number of at least 1")
    every = int(every)
    if not 0.0 < band < 1.0:
        raise DataError(f"anti-alias band {band:g}: expected a fraction of the new Nyquist frequency in (0, 1)")
    if every == 1:
        return t, y
    if t.size < 2:
        raise DataError("fewer than two samples to decimate")
    rate = 1.0 / float(np.median(np.diff(t)))
    sos = butter(ORDER, cutoff(rate, every, band) / (0.5 * rate), output="sos")
    pad = 3 * (2 * sos.shape[0] + 1)
    if t.size <= pad:
        raise DataError(f"{t.size} samples: the anti-alias filter needs more than {pad}")
    yf = sosfiltfilt(sos, y, axis=0)
    return t[::every].copy(), yf[::every].copy()


def decimated(data: FlightData, every: int, band: float = BAND) -> FlightData:
    """``data`` with its measurements decimated by :func:`decimate` and its flight conditions
    taken at the retained samples.

    Examples
    --------
    >>> from estimator.decimation import decimated
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("table1_noisy.mcap")).flight_data()
    >>> d = decimated(data, 4)
    >>> data.n, d.n, round(float(d.t[1] - d.t[0]) / float(data.t[1] - data.t[0]))
    (100, 25, 4)
    """
    t, y = decimate(data.t, data.y, every, band)
    if every == 1:
        return data
    i = slice(None, None, int(every))
    return FlightData(t, y, data.V[i], data.qbar[i], data.p[i], data.vehicle, data.pdot[i])
