"""The weathercock frequency measured by fitting the epicycle, against the truth of synthetic
swings and of the bundled simulated flight, and the windows lengthened to hold enough cycles."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimator.data import FlightData, Vehicle
from estimator.windows.along import coast_windows, lengthened
from estimator.windows.epicycle import epicycle, measured_frequency
from recordings import bundled
from replay import read_recording

VEHICLE = Vehicle(mass=30.0, inertia_lateral=30.0, inertia_roll=0.17, diameter=0.157, ref_area=0.0194)


def swing(f_hz, seconds, arms=(0.03, 0.01), qbar=(3000.0, 1500.0), spin=-8.0, noise=0.002, seed=1, rate=100.0):
    """Body rates of a vehicle whose non-rolling weathercock frequency is ``f_hz`` at the span's
    mean dynamic pressure, which falls linearly from ``qbar[0]`` to ``qbar[1]``: the two arms of
    the epicycle (stiffness following the dynamic pressure), a trim fixed in body axes, white noise."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    q = np.linspace(*qbar, t.size)
    w_alpha = 2 * np.pi * f_hz * np.sqrt(q / q.mean())                # instantaneous
    wg = VEHICLE.inertia_roll * spin / (2 * VEHICLE.inertia_lateral)
    W = np.sqrt(wg ** 2 + w_alpha ** 2)
    phase = np.concatenate(([0.0], np.cumsum(0.5 * (W[1:] + W[:-1]) * np.diff(t))))
    roll = spin * t
    xi = (arms[0] * np.exp(-0.2 * t + 1j * (wg * t + phase + 0.3))
          + arms[1] * np.exp(-0.1 * t + 1j * (wg * t - phase - 1.1)))
    body = xi * np.exp(-1j * roll) + (0.02 - 0.01j)                   # the trim: constant in body axes
    rng = np.random.default_rng(seed)
    y = np.zeros((t.size, 4))
    y[:, 0] = body.real + noise * rng.standard_normal(t.size)
    y[:, 1] = body.imag + noise * rng.standard_normal(t.size)
    y[:, 2:] = 0.05 * rng.standard_normal((t.size, 2))
    return FlightData(t, y, np.full(t.size, 100.0), q, np.full(t.size, spin), VEHICLE)


@pytest.mark.parametrize("arms", [(0.03, 0.01), (0.02, 0.02), (0.0, 0.03)], ids=["nutation", "planar", "precession"])
def test_a_swing_of_one_cycle_reads_its_frequency_within_a_percent(arms):
    data = swing(0.6, 2.0, arms=arms)                                  # 1.2 cycles, the pressure halving
    e = epicycle(data)
    assert e is not None and abs(e.hz / 0.6 - 1) < 0.01, e
    assert e.rms < 0.004                                               # down to the noise (0.002 a channel)


def test_noise_alone_has_no_frequency():
    assert epicycle(swing(0.6, 2.0, arms=(0.0, 0.0), noise=0.01)) is None


def test_the_simulated_flight_reads_the_truth_of_its_static_moment():
    scenario = json.loads(bundled("scenarios/long_flight.json").read_text())
    veh, cma = scenario["vehicle"], scenario["truth"]["Cma"]
    data = read_recording(bundled("long_flight.mcap")).flight_data()
    for a in (0.0, 1.0, 2.0, 3.0):
        i, j = np.searchsorted(data.t, (a, a + 0.5))
        w = data.samples(int(i), int(j))
        m_alpha = np.mean(w.qbar) * veh["ref_area"] * veh["diameter"] * cma / veh["inertia_lateral"]
        truth = np.sqrt(-m_alpha) / (2 * np.pi)
        assert abs(measured_frequency(w) / truth - 1) < 0.01, (a, measured_frequency(w), truth)


def test_windows_are_lengthened_to_hold_the_cycles_asked_for():
    data = swing(0.5, 12.0, qbar=(2000.0, 2000.0))
    plain = list(coast_windows(data, 2.0, 2.0))
    long = list(coast_windows(data, 2.0, 2.0, cycles=2))
    assert len(plain) == len(long) == 6
    assert all(abs((w.t[-1] - w.t[0]) - 1.99) < 1e-6 for w in plain)
    middle = long[2]
    assert 3.9 < middle.t[-1] - middle.t[0] < 4.1                      # 2 cycles of 0.5 Hz
    assert abs(0.5 * (middle.t[0] + middle.t[-1]) - 0.5 * (plain[2].t[0] + plain[2].t[-1])) < 0.02
    assert long[0].t[0] == data.t[0] and long[-1].t[-1] == data.t[-1]  # moved inside the data at the ends
    fast = swing(3.0, 6.0, qbar=(2000.0, 2000.0))
    w = next(coast_windows(fast, 2.0, 2.0))
    assert lengthened(fast, w, 2) is w                                 # 6 cycles already


def test_cycles_must_be_positive():
    from estimator.errors import DataError
    with pytest.raises(DataError, match="cycles"):
        next(coast_windows(swing(0.5, 4.0), 2.0, 2.0, cycles=0))
