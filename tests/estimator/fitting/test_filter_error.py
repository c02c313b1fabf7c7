"""The filter-error method: the Kalman filter's exact sensitivities, its reduction to output error
without process noise, and what it recovers in turbulence where output error fails."""

from __future__ import annotations

import numpy as np
import pytest

from estimator import FlightData, FlightHistory, Model, Vehicle, fit, predict, simulate
from estimator.errors import FitError
from estimator.fitting.filter_error import fit_filter_error
from estimator.prediction.filter import Noise, innovations
from recordings import bundled
from replay import read_recording

VEHICLE = Vehicle(10.0, 0.5, 0.02, 0.1, 0.007853981633974483)
TRUTH = {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0, "gyro_wn": 150.0, "gyro_zeta": 0.6}
NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}


def _long_flight(start, end, free=("gyro_wn",)):
    rec = read_recording(bundled("long_flight.mcap"))
    model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    ps = model.default_parameters()
    for k, v in rec.instruments().items():
        ps = ps.fixed(k, v)
    for k in free:
        ps = ps.freed(k)
    return model, ps, rec.flight_data(start=start, end=end)


def _table1():
    rec = read_recording(bundled("table1_noisy.mcap"))
    model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    ps = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    for k, v in rec.instruments().items():
        ps = ps.fixed(k, v)
    return model, ps, rec.flight_data()


@pytest.mark.parametrize("case", ["constant", "varying"])
def test_the_filters_sensitivities_agree_with_differences(case):
    if case == "constant":
        model, ps, data = _table1()
        ps = ps.freed("gyro_wn").freed("Cmq").with_values({"Cma": -1.1, "Cza": -1.45, "w0": 10.0, "q0": -10.0})
    else:
        model, ps, data = _long_flight(1.0, 1.2)
        ps = ps.with_values({"Cma": -8.0, "Cza": -4.0, "w0": 3.0, "q0": 1.0})
    theta = ps.vector()
    noise = Noise(1e-6, 0.05, 0.3, np.array([1e-4, 1e-4, 1e-2, 1e-2]))
    inn = innovations(model, ps, data, theta, noise)
    phi = np.concatenate((theta, noise.vector()))
    P = theta.size
    grad = inn.gradient()
    for name in ("w0", "Cza", "Cma", "Cmq", "gyro_wn", "gust_variance", "gust_tau", "q_moment", "r_q", "r_az"):
        j = list(inn.names).index(name)
        step = 1e-5 * max(abs(phi[j]), 1e-3)
        up, down = phi.copy(), phi.copy()
        up[j] += step
        down[j] -= step
        a, b = (innovations(model, ps, data, v[:P], Noise.of(v[P:]), jacobian=False) for v in (up, down))
        dnu = (a.nu - b.nu) / (2 * step)
        assert np.abs(dnu - inn.dnu[:, :, j]).max() <= 1e-4 * np.abs(dnu).max(), name
        dcost = (a.cost - b.cost) / (2 * step)
        assert grad[j] == pytest.approx(dcost, rel=1e-4, abs=1e-6 * np.abs(grad).max()), name


@pytest.mark.parametrize("case", ["constant", "varying"])
def test_without_process_noise_the_filter_predicts_what_output_error_does(case):
    model, ps, data = _table1() if case == "constant" else _long_flight(1.0, 1.2)
    theta = ps.vector()
    inn = innovations(model, ps, data, theta, Noise(0.0, 0.05, 0.0, np.array([1e-4, 1e-4, 1e-2, 1e-2])))
    out = predict(model, ps, data, theta)
    assert np.abs(inn.predicted - out.y).max() <= 1e-9 * np.abs(out.y).max()
    tol = 1e-9 if case == "constant" else 1e-4          # the varying filter's knots interpolate
    assert np.abs(-inn.dnu[:, :, :theta.size] - out.jac).max() <= tol * np.abs(out.jac).max()


@pytest.mark.parametrize("case", ["constant", "varying"])
def test_without_process_noise_in_the_data_filter_error_is_output_error(case):
    model, ps, data = _table1() if case == "constant" else _long_flight(1.5, 2.0)
    oe = fit(model, data, ps)
    fe = fit_filter_error(oe, data)
    assert fe.converged and fe.method == "filter-error"
    for n in oe.free_names:
        assert abs(fe.value(n) - oe.value(n)) <= 0.1 * oe.sigma(n), n
    noise_floor = np.array([NOISE[c] for c in ("q", "r", "ay", "az")])
    if case == "varying":         # the bundled flight's noise is the scenario's
        sig = np.array([c.sigma for c in fe.channels.values()])
        assert np.all(np.abs(sig / noise_floor - 1) < 0.1)


def test_in_turbulence_filter_error_finds_the_damping_that_output_error_loses():
    t = np.arange(600) * 1e-3
    gusts = {"gust_sigma": 0.003, "gust_tau": 0.2}      # 100 m of correlation at 500 m/s
    sim = simulate(VEHICLE, FlightHistory.constant(500.0, 1.0e5, 50.0), TRUTH, ["gyro_dynamics"], t,
                   [2.0, 6.0, 3.0, -1.0], noise=NOISE, seed=3, turbulence=gusts)
    data = FlightData(t, sim.y, sim.V, sim.qbar, sim.p, VEHICLE)
    model = Model(["gyro_dynamics"])
    ps = model.default_parameters().fixed("gyro_wn", 150.0).fixed("gyro_zeta", 0.6)
    oe = fit(model, data, ps)
    fe = fit_filter_error(oe, data)
    assert fe.converged
    # output error: every misfit taken for sensor noise, a damping far off and a sigma that hides it
    assert abs(oe.value("Cmq") - TRUTH["Cmq"]) > 5 * oe.sigma("Cmq")
    # filter error: the damping and the static moment within their sigmas, the gusts found
    for n in ("Cmq", "Cma", "Cza"):
        assert abs(fe.value(n) - TRUTH[n]) < 3 * fe.sigma(n), (n, fe.value(n), fe.sigma(n))
    assert fe.value("Cmq") < 0 and fe.sigma("Cmq") < 0.1 * abs(fe.value("Cmq"))
    assert 0.5 < np.sqrt(fe.value("gust_variance")) / gusts["gust_sigma"] < 2.0
    assert 0.3 < fe.value("gust_tau") / gusts["gust_tau"] < 3.0
    sig = np.array([c.sigma for c in fe.channels.values()])
    assert np.all(np.abs(sig / np.array(list(NOISE.values())) - 1) < 0.2)


def test_process_noise_of_one_kind_holds_the_other_at_zero():
    """Gusts alone in the data: the fit with gusts alone holds the moment disturbance at zero, finds
    the same damping as the fit with both, and an unknown kind is refused by name."""
    t = np.arange(600) * 1e-3
    gusts = {"gust_sigma": 0.003, "gust_tau": 0.2}
    sim = simulate(VEHICLE, FlightHistory.constant(500.0, 1.0e5, 50.0), TRUTH, ["gyro_dynamics"], t,
                   [2.0, 6.0, 3.0, -1.0], noise=NOISE, seed=3, turbulence=gusts)
    data = FlightData(t, sim.y, sim.V, sim.qbar, sim.p, VEHICLE)
    model = Model(["gyro_dynamics"])
    ps = model.default_parameters().fixed("gyro_wn", 150.0).fixed("gyro_zeta", 0.6)
    oe = fit(model, data, ps)
    both = fit_filter_error(oe, data)
    only = fit_filter_error(oe, data, process_noise=("gusts",))
    assert only.converged
    assert only.value("q_moment") == 0.0 and only.sigma("q_moment") == 0.0
    assert only.value("gust_variance") > 0
    for n in ("Cmq", "Cma", "Cza"):
        assert abs(only.value(n) - TRUTH[n]) < 3 * only.sigma(n), n
        assert abs(only.value(n) - both.value(n)) < 0.5 * both.sigma(n), n
    moment = fit_filter_error(oe, data, process_noise=("moment",))
    assert moment.value("gust_variance") == 0.0 and moment.sigma("gust_variance") == 0.0
    # the moment disturbance alone cannot mimic gusts that also push the accelerometers
    assert moment.cost > only.cost
    with pytest.raises(FitError, match="process noise wind: expected some of gusts, moment"):
        fit_filter_error(oe, data, process_noise=("wind",))

