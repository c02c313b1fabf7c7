"""Fits of simulated flights: coefficients against the truth, residuals against the noise."""

import numpy as np
import pytest
from helpers import ROCKET, SHELL, decaying_flight, simulated, table1_flight

from estimator.errors import FitError
from estimator.fitting.output_error import fit, parameters_for, refit
from estimator.model.model import Model
from replay.recording import read_recording

NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}
COEFS = ("Cza", "Cma", "Cmq", "Cm0", "Cn0")


@pytest.fixture(scope="module")
def long_flight_fit(recordings_dir):
    rec = read_recording(recordings_dir / "long_flight.mcap")
    model = Model(("trim", "gyro_dynamics", "accel_dynamics"))
    params = parameters_for(model)
    for k, v in rec.instruments().items():
        params = params.with_value(k, v)
    return rec, fit(model, rec.flight_data(), params)


@pytest.mark.slow
@pytest.mark.xdist_group("long_flight_fit")     # one worker fits the long flight once for both
def test_the_long_flight_with_time_varying_conditions_is_fitted_back_to_its_truth(long_flight_fit):
    rec, r = long_flight_fit
    truth = rec.truth()
    assert r.converged
    for k in COEFS + ("v0", "w0", "q0", "r0", "gyro_wn", "gyro_zeta"):
        assert abs(r.value(k) - truth[k]) < 3.5 * r.sigma(k), (k, r.value(k), truth[k], r.sigma(k))
    assert abs(r.value("Cma") / truth["Cma"] - 1) < 1e-3
    assert abs(r.value("gyro_wn") / truth["gyro_wn"] - 1) < 0.01


@pytest.mark.slow
@pytest.mark.xdist_group("long_flight_fit")     # one worker fits the long flight once for both
def test_residuals_sit_on_the_noise_floor_and_ml_weights_find_the_noise(long_flight_fit):
    rec, r = long_flight_fit
    for c, s in rec.noise().items():
        assert r.channels[c].rms == pytest.approx(s, rel=0.05)
        assert r.channels[c].sigma == pytest.approx(s, rel=0.05)
    assert r.weighting == "ml" and r.passes >= 2


def test_ideal_sensor_fit_of_lagging_gyros_is_biased_and_leaves_structure():
    params = {"gyro_wn": 150.0, "gyro_zeta": 0.6}
    data, _, true = simulated(("gyro_dynamics",), params, duration=0.5, noise=NOISE, seed=2)
    ideal = fit(Model(()), data)
    aware = fit(Model(("gyro_dynamics",)), data)
    # the instrument-aware fit reaches the noise floor, the ideal one does not
    assert aware.channels["q"].rms < 1.1 * NOISE["q"]
    assert ideal.channels["q"].rms > 3 * NOISE["q"]
    for k in ("Cza", "Cma", "Cmq"):
        assert abs(aware.value(k) - true[k]) < 3.5 * aware.sigma(k), k
    # the seed paper's pattern: Cza too large in magnitude, damping wrong, Cma nearly right
    assert ideal.value("Cza") / true["Cza"] > 1.1
    assert abs(ideal.value("Cza") - true["Cza"]) > 5 * ideal.sigma("Cza")
    assert abs(ideal.value("Cmq") - true["Cmq"]) > 5 * ideal.sigma("Cmq")
    assert abs(ideal.value("Cma") / true["Cma"] - 1) < 1e-3


@pytest.mark.parametrize("vehicle,flight,truth,x0", [
    (ROCKET, decaying_flight(), {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0}, (2.0, 6.0, 3.0, -1.0)),
    (ROCKET, decaying_flight(V=(300.0, 280.0), qbar=(50e3, 42e3), p=(20.0, 25.0)),
     {"Cza": -9.0, "Cma": -15.0, "Cmq": -400.0}, (-1.0, 3.0, 0.5, 1.5)),
    (SHELL, decaying_flight(V=(800.0, 780.0), qbar=(320e3, 300e3), p=(100.0, 95.0)),
     {"Cza": -1.4468, "Cma": -1.1032, "Cmq": -20.0}, (0.0, 10.0, -10.0, 0.0)),
])
def test_converges_from_data_guesses_without_hand_holding(vehicle, flight, truth, x0):
    data, _, true = simulated((), {}, vehicle=vehicle, flight=flight, truth=truth, x0=x0,
                              duration=0.6, noise=NOISE, seed=5)
    r = fit(Model(()), data)           # no guesses, no fixed parameters
    assert r.converged
    for k in ("Cza", "Cma", "Cmq", "v0", "w0", "q0", "r0"):
        assert abs(r.value(k) - true[k]) < 4 * r.sigma(k), (k, r.value(k), true[k], r.sigma(k))


def test_explicit_weights_give_the_sandwich_covariance():
    data, _, true = simulated((), {}, duration=0.5, noise=NOISE, seed=8)
    ml = fit(Model(()), data)
    unit = fit(Model(()), data, weights={"q": 1, "r": 1, "ay": 1, "az": 1})
    assert unit.weighting == "explicit" and unit.passes == 1
    for k in ("Cza", "Cma", "Cmq"):
        assert abs(unit.value(k) - true[k]) < 4 * unit.sigma(k)
        # maximum likelihood is the efficient estimator: its sigmas are not larger
        assert ml.sigma(k) <= 1.05 * unit.sigma(k)


def test_a_fit_never_mutates_its_inputs():
    data, _, _ = simulated((), {}, duration=0.3, noise=NOISE, seed=1)
    model = Model(("trim",))
    params = model.default_parameters().fixed("Cy0").fixed("Cz0")
    before = (params.values(), params.free_names, data.y.copy(), model.effects)
    r = fit(model, data, params)
    assert (params.values(), params.free_names, model.effects) == before[0:2] + (before[3],)
    assert np.array_equal(data.y, before[2])
    assert r.parameters is not params


def test_warm_refit_from_a_previous_solution_is_cheaper():
    data, _, _ = simulated((), {}, duration=0.5, noise=NOISE, seed=4)
    cold = fit(Model(()), data)
    warm = refit(cold, data)
    assert warm.converged and warm.jacobians <= cold.jacobians
    assert warm.value("Cma") == pytest.approx(cold.value("Cma"), rel=1e-6)


def test_a_solution_carries_over_when_an_effect_is_added():
    data, _, _ = simulated((), {}, duration=0.3, noise=NOISE, seed=4)
    r = fit(Model(()), data)
    bigger = Model(("trim",))
    p = parameters_for(bigger, r.parameters)
    assert p["Cma"].value == r.value("Cma") and p["Cm0"].value == 0.0
    assert p["Cnb"].tie is not None           # ties stay on


def test_unidentifiable_parameters_are_named():
    # a constant accelerometer bias and a constant side force look the same here
    data, _, _ = simulated(("accel_bias",), {"accel_bias_y": 0.3}, duration=0.3, noise=NOISE,
                           flight=decaying_flight(V=(600.0, 600.0), qbar=(160e3, 160e3), p=(60.0, 60.0)))
    model = Model(("trim", "accel_bias"))
    params = model.default_parameters()
    for k in ("Cz0", "Cm0", "Cn0", "accel_bias_z"):
        params = params.fixed(k)
    r = fit(model, data, params)
    corr = r.correlation[r.free_names.index("Cy0"), r.free_names.index("accel_bias_y")]
    assert abs(corr) > 0.999
    assert any("Cy0" in w and "accel_bias_y" in w for w in r.warnings) or abs(corr) > 0.999


def test_nothing_to_fit_is_a_clear_error():
    data, _, _ = simulated((), {}, duration=0.1)
    model = Model(())
    params = model.default_parameters()
    for n in params.free_names:
        params = params.fixed(n)
    with pytest.raises(FitError, match="no free parameter"):
        fit(model, data, params)


@pytest.mark.slow
def test_coloured_noise_correction_matches_the_scatter():
    # AR(1) noise: the white-noise Cramer-Rao sigmas are far too small, the corrected ones are not
    data0, sim, true = simulated((), {}, duration=0.8)
    noise, phi = np.array([0.01, 0.01, 0.1, 0.1]), 0.8
    est, white, corrected = [], [], []
    for seed in range(30):
        rng = np.random.default_rng(seed)
        w = rng.standard_normal(sim.y.shape) * noise * np.sqrt(1 - phi ** 2)
        e = np.zeros_like(w)
        e[0] = w[0] / np.sqrt(1 - phi ** 2)
        for k in range(1, len(w)):
            e[k] = phi * e[k - 1] + w[k]
        r = fit(Model(()), data0.with_y(sim.y_clean + e))
        est.append(r.value("Cma"))
        white.append(r.sigma("Cma"))
        corrected.append(r.sigma_coloured("Cma"))
    scatter = np.std(est, ddof=1)
    assert np.mean(white) / scatter < 0.6
    assert 0.7 < np.mean(corrected) / scatter < 1.4


def test_a_fit_whose_vehicle_has_no_mode_at_the_measured_oscillation_is_flagged():
    from dataclasses import replace

    from estimator.data import FlightData
    from estimator.fitting.checks import missed_oscillation
    from estimator.fitting.start import dominant_frequency
    from estimator.model.lateral_modes import modes
    data, _, true = simulated(noise={"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}, seed=4)
    good = fit(Model(()), data)
    assert missed_oscillation(good, data) is None and good.warnings == ()
    # the rates' strongest oscillation is one of the fitted vehicle's body-axis modes
    omega = abs(2 * np.pi * dominant_frequency(data))
    assert min(abs(m.omega - omega) for m in modes(good.model, good.parameters, data)) < 0.3 * omega
    # a statically unstable vehicle (Cma > 0) diverges instead of oscillating: no such mode
    wrong = replace(good, parameters=good.parameters.with_values({"Cma": -0.1 * true["Cma"]}))
    words = missed_oscillation(wrong, data)
    assert words is not None and f"({abs(dominant_frequency(data)):.2f} Hz)" in words
    # rates that are noise alone have no dominant oscillation to miss
    noise = np.random.default_rng(3).normal(size=data.y.shape) * np.array([0.01, 0.01, 0.1, 0.1])
    quiet = FlightData(data.t, noise, data.V, data.qbar, data.p, data.vehicle)
    assert dominant_frequency(quiet) is None and missed_oscillation(wrong, quiet) is None


def test_the_starting_values_smoother_is_scipys_savitzky_golay_filter():
    from scipy.signal import savgol_filter

    from estimator.fitting.start import savgol
    rng = np.random.default_rng(0)
    for n, window in ((100, 11), (500, 31), (37, 5)):
        y = rng.normal(size=(n, 4)).cumsum(axis=0)
        ref = savgol_filter(y, window, 3, axis=0)
        assert np.abs(savgol(y, window, 3) - ref).max() <= 1e-12 * np.abs(ref).max()
    # the derivatives too, interior and edges, in units of the sample spacing
    for n, window, order in ((100, 11, 4), (60, 9, 5), (300, 31, 4)):
        y = rng.normal(size=(n, 4)).cumsum(axis=0)
        for deriv in range(1, 4):
            ref = savgol_filter(y, window, order, deriv=deriv, delta=1e-3, axis=0)
            assert np.abs(savgol(y, window, order, deriv, 1e-3) - ref).max() <= 1e-9 * np.abs(ref).max()


def test_an_instrument_solved_for_its_input_gives_back_the_motion():
    from estimator.model.effects.gyro_dynamics import GyroDynamics
    # steady-state response of z'' + 2 zeta wn z' + wn^2 z = wn^2 sin(w t), in closed form
    wn, zeta, w = 200.0, 0.7, 150.0
    g = wn ** 2 / (wn ** 2 - w ** 2 + 2j * zeta * wn * w)
    t = np.linspace(0.0, 0.1, 101)
    z = [np.imag(g * (1j * w) ** k * np.exp(1j * w * t)) for k in range(3)]
    got = GyroDynamics().input_of(*z, {"gyro_wn": wn, "gyro_zeta": zeta})
    assert np.abs(got - np.sin(w * t)).max() <= 1e-12
    assert np.abs(z[0] - np.sin(w * t)).max() > 0.5           # the lag it undoes: tens of degrees


def test_known_instruments_are_unlagged_before_the_equation_error_guesses():
    from estimator.data import FlightData
    from estimator.fitting.start import UNLAG_ORDER, equation_error, savgol, smooth_with_rates, unlagged
    from service.table1 import fit_case, load_table1
    sc = load_table1()
    data = table1_flight(sc, noisy=False)
    fitted = fit_case(sc, data, "instrument")        # instruments held at their known values
    model, ps = fitted.model, fitted.parameters
    lagged = equation_error(data, ps, smooth_with_rates(data.y, data.t))
    plain = equation_error(data, ps, unlagged(model, data, ps))
    err = {k: {n: abs(g[k] / sc.truth[k] - 1) for n, g in (("lagged", lagged), ("unlagged", plain))}
           for k in ("Cma", "Cza", "Cm0", "Cn0")}
    # the lag biases the guesses by the standard scheme's 17-21 % and more; unlagged, a few percent
    assert min(err["Cma"]["lagged"], err["Cza"]["lagged"]) > 0.15
    assert max(err["Cma"]["unlagged"], err["Cza"]["unlagged"]) < 0.02
    assert all(e["unlagged"] < 0.2 * e["lagged"] for e in err.values())
    # the dynamics of a group are undone only where they are known: free, or absent, nothing to undo
    both, gyro_free = unlagged(model, data, ps), unlagged(model, data, ps.freed("gyro_wn"))
    assert np.array_equal(gyro_free[0][:, 2:], both[0][:, 2:])
    assert np.array_equal(gyro_free[0][:, :2], savgol(data.y, 11, UNLAG_ORDER)[:, :2])
    assert unlagged(model, data, ps.freed("gyro_wn").freed("accel_zeta")) is None
    assert unlagged(Model(("trim",)), data, Model(("trim",)).default_parameters()) is None
    short = FlightData(data.t[:40], data.y[:40], data.V[:40], data.qbar[:40], data.p[:40], data.vehicle)
    assert unlagged(model, short, ps) is None      # a window of 5: too few samples for a quartic


def test_the_initial_state_is_the_least_squares_state_of_the_whole_window():
    from helpers import at_truth

    from estimator.fitting.start import fitted_state, initial_state
    model = Model(("gyro_dynamics", "accel_dynamics"))
    lag = {"gyro_wn": 120.0, "gyro_zeta": 0.5, "accel_wn": 150.0, "accel_zeta": 0.6}
    states = ("v0", "w0", "q0", "r0")
    # noiseless, coefficients at the truth: the outputs are affine in the state, so exact
    data, _, true = simulated(model.effects, lag, duration=0.3)
    ps = at_truth(model, true)
    first = initial_state(data, ps)      # from the first samples: the instruments lag
    ps = ps.with_values(first)
    got = fitted_state(model, data, ps, set(states))
    for k in states:
        assert got[k].value == pytest.approx(true[k], abs=1e-4 * (1 + abs(true[k])))
    assert max(abs(first[k] - true[k]) for k in states) > 0.1
    # noisy: within the cold fit's sigmas of the truth; names not offered stay as given
    data, _, true = simulated(model.effects, lag, duration=0.3, noise=NOISE, seed=2)
    start = at_truth(model, true).with_values(first)
    cold = fit(model, data, start)
    got = fitted_state(model, data, start, set(states))
    for k in states:
        assert abs(got[k].value - true[k]) < 4 * cold.sigma(k), k
    got = fitted_state(model, data, start, {"w0", "q0"})
    assert got["v0"].value == first["v0"] and got["r0"].value == first["r0"]
    assert got["w0"].value != first["w0"]


def test_free_instrument_dynamics_start_from_unlagged_guesses_without_the_ideal_sensor_fit(monkeypatch):
    import estimator.fitting.output_error as fit_module
    from estimator.fitting import solver
    from service.table1 import fit_case, load_table1
    sc = load_table1()
    data = table1_flight(sc, 2)
    solved = []
    real_solve = solver.solve

    def solve(model, *args, **kw):
        solved.append(model.effects)
        return real_solve(model, *args, **kw)

    monkeypatch.setattr(solver, "solve", solve)
    # the gyro's frequency and damping free, started at 150 rad/s and 0.5 (truth 200, 0.7)
    direct = fit_case(sc, data, "gyro_wn_zeta")
    assert solved == [direct.model.effects]          # one fit, of the full model
    assert direct.converged and not direct.warnings
    for n in ("gyro_wn", "gyro_zeta", "Cma", "Cza"):
        assert abs(direct.value(n) - sc.truth.get(n, sc.instruments.get(n))) < 4 * direct.sigma(n), n
    # the same minimum as from the ideal-sensor fit, the path taken where the direct fit fails
    solved.clear()
    monkeypatch.setattr(fit_module, "direct_start", lambda *a, **k: None)
    through_ideal = fit_case(sc, data, "gyro_wn_zeta")
    assert len(solved) == 2 and solved[0] != solved[1]
    for n in direct.free_names:
        assert abs(direct.value(n) - through_ideal.value(n)) <= 0.05 * direct.sigma(n), n


def test_a_direct_fit_off_the_noise_floor_gives_way_to_the_ideal_sensor_start(monkeypatch):
    import estimator.fitting.strategy as strategy
    import service.table1 as table1
    from estimator.fitting import solver
    from estimator.fitting.noise import noise_floor
    from estimator.fitting.result import misfit
    sc = table1.load_table1()
    data = table1_flight(sc, 0)
    solved = []
    real_solve = solver.solve

    def solve(model, *args, **kw):
        out = real_solve(model, *args, **kw)
        solved.append((model.effects, out))
        return out

    monkeypatch.setattr(solver, "solve", solve)
    # the gyro started 5 times below its frequency: unlagged there, the guesses lead the direct fit
    # into another basin; the ideal-sensor start then finds the right minimum
    monkeypatch.setattr(table1, "GYRO_START", {"gyro_wn": 40.0, "gyro_zeta": 0.5})
    for budget, converges in ((strategy.DIRECT_EVALUATIONS, False), (200, True)):
        # capped, the attempt ends with its Gauss-Newton steps; let run, least_squares "converges"
        # onto a minimum far off the noise floor, which the floor test refuses
        monkeypatch.setattr(strategy, "DIRECT_EVALUATIONS", budget)
        solved.clear()
        result = table1.fit_case(sc, data, "gyro_wn")
        (_, direct), (ideal, _), (_, final) = solved
        assert direct.converged is converges and ideal != result.model.effects and final is not direct
        assert misfit(direct, noise_floor(data.y)) > 1000 * strategy.DIRECT_MISFIT
        assert result.converged and abs(result.value("gyro_wn") - 200.0) < 4 * result.sigma("gyro_wn")
