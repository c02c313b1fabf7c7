"""Decimation with an anti-alias low-pass near the new Nyquist frequency, and the filter-error fit
of decimated data: the noise stays white enough to be told from process noise."""

from __future__ import annotations

import numpy as np
import pytest

from estimator import FlightData, FlightHistory, Model, Vehicle, fit, simulate
from estimator.decimation import BAND, decimate, decimated
from estimator.errors import DataError
from estimator.fitting.filter_error import GUST_TAU_SAMPLES, fit_filter_error

VEHICLE = Vehicle(10.0, 0.5, 0.02, 0.1, 0.007853981633974483)
TRUTH = {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0, "gyro_wn": 150.0, "gyro_zeta": 0.6}
NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}


def lag_one(x):
    x = x - x.mean()
    return float(x[1:] @ x[:-1] / (x @ x))


def test_the_noise_left_is_white_at_the_new_rate_and_the_vibration_above_the_band_is_gone():
    rate, every, sigma = 800.0, 16, 0.01                   # to 50 Hz: cut at 20 Hz
    t = np.arange(40000) / rate
    motion = 0.3 * np.sin(2 * np.pi * 2.0 * t)
    vibration = 0.5 * np.sin(2 * np.pi * 28.0 * t)         # 1.4 times the cut-off
    noise = sigma * np.random.default_rng(2).normal(size=t.size)
    td, yd = decimate(t, np.column_stack([motion + vibration, noise]), every)
    assert np.allclose(td, t[::every]) and yd.shape == (td.size, 2)
    inner = slice(50, -50)                                 # the filter's ends
    assert np.abs(yd[inner, 0] - motion[::every][inner]).max() < 0.005 * 0.5      # 46 dB down, the motion kept
    kept = yd[inner, 1]
    assert abs(kept.std() / (sigma * np.sqrt(BAND / every)) - 1) < 0.1           # the band's share of the noise
    # white at the new rate (a flat band to 0.8 of Nyquist: lag-one correlation sin(0.8 pi) / 0.8 pi = 0.23),
    # where a cut at a fifth of the new rate leaves noise correlated from sample to sample
    assert abs(lag_one(kept)) < 0.3
    _, narrow = decimate(t, noise[:, None], every, band=0.4)
    assert lag_one(narrow[inner, 0]) > 0.6


@pytest.mark.parametrize("every, band, words", [(0, 0.8, "decimation factor 0"), (2.5, 0.8, "whole number"),
                                                (4, 1.0, "anti-alias band 1"), (4, 0.0, "in (0, 1)")])
def test_bad_factors_and_bands_are_refused_by_name(every, band, words):
    t = np.arange(200) * 1e-3
    with pytest.raises(DataError, match=words.replace("(", r"\(").replace(")", r"\)")):
        decimate(t, np.zeros((200, 4)), every, band)


def _turbulent(seed, rate=1000.0, duration=1.2, qbar=1.0e5, truth=TRUTH):
    t = np.arange(int(duration * rate)) / rate
    sim = simulate(VEHICLE, FlightHistory.constant(500.0, qbar, 50.0), truth, ["gyro_dynamics"], t,
                   [2.0, 6.0, 3.0, -1.0], noise=NOISE, seed=seed, turbulence={"gust_sigma": 0.003, "gust_tau": 0.2})
    return FlightData(t, sim.y, sim.V, sim.qbar, sim.p, VEHICLE)


def test_filter_error_on_decimated_data_finds_the_coefficients_and_the_noise_the_filter_passed():
    """1 kHz decimated to 200 Hz: at that rate the gusts' steps reach the accelerometers with several
    times their noise, the likelihood hardly sees the accelerometers' measurement noise, and without
    the floor it takes their variances to zero (and never converges); with it the fit converges,
    every sigma near the noise the anti-alias filter passed."""
    data = decimated(_turbulent(3), 5)
    model = Model(["gyro_dynamics"])
    ps = model.default_parameters().fixed("gyro_wn", 150.0).fixed("gyro_zeta", 0.6)
    oe = fit(model, data, ps)
    fe = fit_filter_error(oe, data)
    assert fe.converged
    for n in ("Cza", "Cma", "Cmq"):
        assert abs(fe.value(n) - TRUTH[n]) < 3 * fe.sigma(n), (n, fe.value(n), fe.sigma(n))
    assert fe.value("Cmq") < 0 and fe.sigma("Cmq") < 0.1 * abs(TRUTH["Cmq"])
    passed = np.array(list(NOISE.values())) * np.sqrt(BAND / 5)
    sig = np.array([c.sigma for c in fe.channels.values()])
    assert np.all(np.abs(sig / passed - 1) < 0.3), sig / passed
    assert fe.value("gust_tau") >= GUST_TAU_SAMPLES * 5e-3 - 1e-12
    loose = fit_filter_error(oe, data, measurement_floor=0.0)
    assert not loose.converged
    assert np.all(np.array([c.sigma for c in loose.channels.values()])[2:] < 0.1 * passed[2:])


def test_a_coefficient_the_data_push_past_its_bound_stays_there_and_the_fit_converges():
    """A growing oscillation (Cmq = +1500, past its bound of +1000): the fit holds Cmq at the bound
    and converges, and says so."""
    data = _turbulent(4, duration=0.6, qbar=1.0e4, truth=dict(TRUTH, Cmq=1500.0))
    model = Model(["gyro_dynamics"])
    ps = model.default_parameters().fixed("gyro_wn", 150.0).fixed("gyro_zeta", 0.6).with_value("Cmq", 900.0)
    oe = fit(model, data, ps)
    fe = fit_filter_error(oe, data)
    assert fe.value("Cmq") == pytest.approx(1000.0)
    assert fe.converged and fe.jacobians < 40
    assert any(w.startswith("at a bound: Cmq") for w in fe.warnings)
