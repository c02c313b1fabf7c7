"""Contract test over every registered effect (conventions: astropy/lmfit style).

For each effect of the catalog: its parameters are declared once with unit,
bounds and meaning; the estimator's sensitivities agree with finite
differences; and a flight simulated with the effect by the independent
simulator is fitted back to the effect's true values.
"""

import inspect

import numpy as np
import pytest
from helpers import TRUE_VALUES, at_truth, simulated

from estimator.fitting.output_error import fit
from estimator.model import effects as catalog
from estimator.model import rigid_body
from estimator.model.effects.base import Stage
from estimator.model.model import Model
from estimator.prediction.paths import predict

NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}


def assert_jacobian_matches_differences(model, ps, data, tol):
    """The estimator's sensitivities against central differences, column by column.

    The linear path's tolerance allows the knots' interpolation of the
    forcing (about 1e-5); the nonlinear path's Jacobian is second order.
    """
    pred = predict(model, ps, data)
    theta = ps.vector()
    for i, n in enumerate(ps.free_names):
        step = 1e-6 * max(1.0, abs(theta[i]))
        d = np.zeros_like(theta)
        d[i] = step
        fd = (predict(model, ps, data, theta + d, False).y
              - predict(model, ps, data, theta - d, False).y) / (2 * step)
        err = np.abs(fd - pred.jac[:, :, i]).max() / (np.abs(fd).max() + 1e-300)
        assert err < tol, (n, err)


def test_every_registered_effect_has_test_values():
    assert set(TRUE_VALUES) == set(catalog.names())


@pytest.mark.parametrize("name", catalog.names())
def test_parameters_are_declared_once_with_unit_bounds_and_meaning(name):
    cls = catalog.REGISTRY[name]
    assert cls.name == name and cls.summary
    assert "Notes" in (cls.__doc__ or "") or "Notes" in inspect.getdoc(cls)   # the formula
    declared = [p.name for p in cls.parameters]
    assert declared and set(declared) == set(TRUE_VALUES[name])
    others = {p.name for c in catalog.REGISTRY.values() if c is not cls for p in c.parameters}
    others |= {p.name for p in rigid_body.PARAMETERS}
    assert not set(declared) & others, "a parameter is declared twice"
    for p in cls.parameters:
        lo, hi = p.bounds
        assert lo < p.default < hi or lo <= p.default <= hi
        assert p.unit and p.description
        assert lo <= TRUE_VALUES[name][p.name] <= hi
    if cls.stage == Stage.DELAY:
        assert cls.parameters[0].bounds[0] == 0.0                   # a delay is not negative
    if cls.stage == Stage.DYNAMICS:
        wn, zeta = cls.parameters
        assert wn.bounds[0] > 0 and zeta.bounds[0] > 0 and zeta.bounds[1] <= 10


def test_the_registry_resolves_names_and_rejects_unknown_ones():
    with pytest.raises(ValueError, match="valid effects: trim, magnus"):
        catalog.get("magnum")
    assert Model(["gyro_dynamics", "trim"]).effects == ("trim", "gyro_dynamics")


@pytest.mark.parametrize("name", catalog.names())
def test_sensitivities_agree_with_finite_differences(name):
    data, _, true = simulated((name,), TRUE_VALUES[name], duration=0.2)
    model = Model((name,))
    ps = at_truth(model, true)
    if name in ("gyro_misalignment", "accel_misalignment", "gyro_scale", "accel_scale"):
        ps = ps.freed("Cyb")          # release a tie too: the Jacobian must follow it
    assert_jacobian_matches_differences(model, ps, data, 5e-5 if model.linear else 2e-2)


@pytest.mark.parametrize("name", catalog.names())
def test_a_simulation_with_the_effect_is_fitted_back_to_its_truth(name):
    values = TRUE_VALUES[name]
    data, sim, true = simulated((name,), values, duration=0.5, noise=NOISE, seed=11)
    model = Model((name,))
    ps = model.default_parameters()
    for k in ("Cza", "Cma", "Cmq"):            # the vehicle is known; x0 and the effect are not
        ps = ps.fixed(k, true[k])
    result = fit(model, data, ps)
    assert result.converged, result.message
    for k, v in values.items():
        est, sig = result.value(k), result.sigma(k)
        assert abs(est - v) < 4 * sig, (k, est, v, sig)
        assert sig < 0.25 * abs(v), (k, sig)               # and the data do determine it
    for c, s in NOISE.items():
        assert result.channels[c].rms < 1.1 * s, (c, result.channels[c].rms)


@pytest.mark.parametrize("cma3", [0.0, -5.0, TRUE_VALUES["cubic_stiffness"]["Cma3"]])
def test_the_nonlinear_sensitivities_agree_where_the_cubic_term_nearly_vanishes(cma3):
    # about the trajectory the tangent of Cma3 follows the motion (delta^2) while F barely
    # changes at small Cma3: knots on F alone interpolated it between distant knots (5e-2 at 0,
    # 1e-2 at -5); the discretisation alone leaves about 1e-4
    data, _, true = simulated(("cubic_stiffness",), TRUE_VALUES["cubic_stiffness"], duration=0.2)
    model = Model(("cubic_stiffness",))
    ps = at_truth(model, true).with_value("Cma3", cma3)
    assert_jacobian_matches_differences(model, ps, data, 1e-3)


@pytest.mark.parametrize("name", ["gyro_dynamics", "accel_dynamics"])
def test_sensitivities_agree_when_only_the_instrument_is_free(name):
    # the instrument's steady start then carries the only complex direction (a real state and maps)
    data, _, true = simulated((name,), TRUE_VALUES[name], duration=0.2)
    model = Model((name,))
    ps = at_truth(model, true)
    for n in ps.free_names:
        if n not in TRUE_VALUES[name]:
            ps = ps.fixed(n, ps[n].value)
    assert set(ps.free_names) == set(TRUE_VALUES[name])
    assert_jacobian_matches_differences(model, ps, data, 5e-5)


def test_sensitivities_agree_when_intervals_are_split():
    # instruments far faster than the sampling: every interval is taken in sub-steps
    data, _, true = simulated(("gyro_dynamics", "gyro_delay"), {"gyro_wn": 2500.0, "gyro_zeta": 0.6,
                                                                "gyro_delay": 0.0023}, duration=0.1)
    model = Model(("gyro_dynamics", "gyro_delay"))
    ps = at_truth(model, true)
    assert_jacobian_matches_differences(model, ps, data, 1e-5)


LTI_EFFECTS = ("trim", "magnus", "gyro_dynamics", "accel_dynamics", "gyro_bias", "accel_bias",
               "accel_lever_arm", "gyro_misalignment", "accel_misalignment", "gyro_scale", "accel_scale")


def test_constant_conditions_take_one_transition_matrix_and_agree_with_the_general_path():
    from estimator.data import FlightData
    from estimator.prediction import constant as lti
    from estimator.prediction.varying import propagate_linear
    model = Model(LTI_EFFECTS)
    values = {k: v for e in LTI_EFFECTS for k, v in TRUE_VALUES[e].items()}
    data, _, true = simulated(LTI_EFFECTS, values, duration=0.137)     # 137 samples: not a power of 2
    const = FlightData(data.t, data.y, np.full(data.n, data.V[0]), np.full(data.n, data.qbar[0]),
                       np.full(data.n, data.p[0]), data.vehicle)
    assert lti.applies(model, const) and not lti.applies(model, data)
    assert not lti.applies(Model(("gyro_delay",)), const)            # delays take the general path
    ps = at_truth(model, true).freed("Cyb")
    for jacobian in (True, False):
        y, jac, z, S = lti.predict_constant(model, ps, const, ps.vector(), jacobian)
        ref = propagate_linear(model, ps, const, ps.vector(), jacobian)
        assert np.abs(y - ref.y).max() <= 1e-12 * np.abs(ref.y).max()
        assert np.abs(z - ref.states).max() <= 1e-12 * np.abs(ref.states).max()
        if jacobian:
            scale = np.abs(ref.jac).max(axis=(0, 1)) + 1e-300
            assert (np.abs(jac - ref.jac).max(axis=(0, 1)) / scale).max() <= 1e-9
            scale = np.abs(ref.sensitivities).max(axis=(0, 1)) + 1e-300
            assert (np.abs(S - ref.sensitivities).max(axis=(0, 1)) / scale).max() <= 1e-9
        else:
            assert S is None
    assert_jacobian_matches_differences(model, ps, const, 5e-5)
    # repeated squaring against the plain recurrence
    B = np.linalg.qr(np.random.default_rng(1).normal(size=(5, 5)))[0] * 0.99
    X0 = np.arange(10.0).reshape(5, 2)
    loop = [X0]
    for _ in range(12):
        loop.append(B @ loop[-1])
    assert np.allclose(lti.powers_applied(B, X0, 13), np.array(loop), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", catalog.names())
def test_the_test_values_are_physically_plausible_and_a_too_slow_instrument_is_not(name):
    cls = catalog.REGISTRY[name]
    values = {p.name: p.default for p in cls.parameters} | TRUE_VALUES[name]
    assert cls.implausible(values, fast_omega=100.0) is None
    if cls.stage == Stage.DYNAMICS:        # below half the fast mode: it would hide the motion
        why = cls.implausible({**values, cls.wn: 40.0}, fast_omega=100.0)
        assert why is not None and cls.wn in why
        assert cls.implausible({**values, cls.wn: 60.0}, fast_omega=100.0) is None


def test_tangents_interpolated_between_knots_give_the_every_sample_jacobian(monkeypatch):
    # time-varying conditions: the tangents are evaluated where the system has changed by
    # KNOT_CHANGE and interpolated between; the values stay exact at every sample
    from estimator.prediction import varying as predict_module
    effects = ("trim", "accel_lever_arm", "gyro_dynamics", "accel_scale", "accel_bias")
    values = {k: v for e in effects for k, v in TRUE_VALUES[e].items()}
    data, _, true = simulated(effects, values, duration=0.3)
    model = Model(effects)
    ps = at_truth(model, true)
    knots = predict(model, ps, data)
    monkeypatch.setattr(predict_module, "knot_intervals", lambda F: np.arange(F.shape[0]))  # every one
    every = predict(model, ps, data)
    assert np.abs(knots.y - every.y).max() <= 1e-13 * np.abs(every.y).max()
    scale = np.abs(every.jac).max(axis=(0, 1))
    err = (np.abs(knots.jac - every.jac).max(axis=(0, 1)) / scale).max()
    assert 0 < err < 1e-5, err


def test_a_jacobian_at_a_point_whose_outputs_are_kept_reuses_their_propagation(monkeypatch):
    # a fit's chord step evaluates the outputs at a point, then the Jacobian there: the
    # values' part (maps at every sample, transitions, state history) is done once
    from estimator.prediction import exponentials as propagate
    from estimator.prediction.reuse import Reuse
    effects = ("trim", "gyro_dynamics", "accel_dynamics")
    values = {k: v for e in effects for k, v in TRUE_VALUES[e].items()}
    data, _, true = simulated(effects, values, duration=0.2)
    model = Model(effects)
    ps = at_truth(model, true)
    theta = ps.vector()
    alone = predict(model, ps, data, theta)
    exponentials = []
    real = propagate.expm_batch
    monkeypatch.setattr(propagate, "expm_batch", lambda F, s: exponentials.append(F.shape[0]) or real(F, s))
    reuse = Reuse()
    outputs = predict(model, ps, data, theta, jacobian=False, reuse=reuse)
    assert exponentials == [data.n - 1]
    both = predict(model, ps, data, theta, reuse=reuse)
    assert exponentials == [data.n - 1]                # no transitions computed again
    assert np.array_equal(both.y, outputs.y) and np.array_equal(both.states, outputs.states)
    scale = np.abs(alone.jac).max(axis=(0, 1))
    assert (np.abs(both.jac - alone.jac).max(axis=(0, 1)) / scale).max() <= 1e-13
    assert np.abs(both.y - alone.y).max() <= 1e-13 * np.abs(alone.y).max()
    # elsewhere, or on other data, nothing is reused
    predict(model, ps, data, theta * (1 + 1e-6), reuse=reuse)
    shorter = type(data)(data.t[:-1], data.y[:-1], data.V[:-1], data.qbar[:-1], data.p[:-1], data.vehicle)
    predict(model, ps, shorter, theta, reuse=reuse)
    assert exponentials == [data.n - 1, data.n - 1, data.n - 2]


def test_an_accelerometer_off_the_spin_axis_is_told_apart_from_a_bias_when_the_spin_changes():
    from helpers import decaying_flight
    values = {"accel_ry": 0.004, "accel_rz": -0.003, "accel_bias_y": 0.4, "accel_bias_z": -0.3}
    effects = ("accel_bias", "accel_radial_offset")
    model = Model(effects)
    spinning_down = decaying_flight(p=(60.0, 20.0))                      # over 0.5 s p^2 falls 2.25 times
    data, _, true = simulated(effects, values, flight=spinning_down, noise=NOISE, seed=5)
    assert np.abs(data.pdot + 40.0).max() < 1e-6                         # p' = -40 rad/s^2, from p
    ps = model.default_parameters()
    for k in ("Cza", "Cma", "Cmq"):
        ps = ps.fixed(k, true[k])
    result = fit(model, data, ps)
    assert result.converged
    for k, v in values.items():
        assert abs(result.value(k) - v) < 4 * result.sigma(k) and result.sigma(k) < 0.25 * abs(v), k
    # at a constant spin the offset reads as a constant: the data cannot tell it from the bias
    steady = decaying_flight(p=(60.0, 60.0))
    data, _, _ = simulated(effects, values, flight=steady, noise=NOISE, seed=5)
    result = fit(model, data, ps)
    assert any("do not identify" in w and "accel_ry" in w for w in result.warnings), result.warnings


def test_the_gyro_tilt_reads_the_roll_rate_into_the_lateral_rates():
    data, sim, true = simulated(("gyro_tilt",), TRUE_VALUES["gyro_tilt"], duration=0.2)
    ideal, _, _ = simulated((), {}, duration=0.2)
    assert np.allclose(data.y[:, 0] - ideal.y[:, 0], 0.01 * sim.p, rtol=1e-6, atol=1e-9)
    assert np.allclose(data.y[:, 1] - ideal.y[:, 1], -0.008 * sim.p, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("name", catalog.names())
def test_unchart_undoes_the_chart_at_the_test_values(name):
    # the screen steps in an effect's local coordinates and hands a refit their parameters back
    cls = catalog.REGISTRY[name]
    values = {p.name: TRUE_VALUES[name][p.name] for p in cls.parameters}
    back = cls.unchart(cls.chart(values))
    assert back.keys() == values.keys()
    for k, v in values.items():
        assert back[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k


def test_an_instrument_without_a_second_order_term_has_no_parameters_in_the_chart():
    cls = catalog.REGISTRY["gyro_dynamics"]
    assert cls.unchart((0.01, 0.0)) is None and cls.unchart((0.01, -1e-6)) is None


def test_the_nonlinear_path_started_from_the_linear_models_states_ends_on_the_same_outputs():
    # the screen and the candidates' refits hand the current (linear) model's states, on the data's
    # grid, to the nonlinear path: a start, not an answer
    data, _, true = simulated(("cubic_stiffness",), TRUE_VALUES["cubic_stiffness"], duration=0.2)
    model = Model(("cubic_stiffness",))
    ps = at_truth(model, true)
    linear = predict(Model(()), at_truth(Model(()), true), data, jacobian=False)
    assert linear.states.shape[0] == data.n
    cold = predict(model, ps, data)
    warm = predict(model, ps, data, guess=linear.states)
    np.testing.assert_allclose(warm.y, cold.y, rtol=0, atol=1e-9 * np.max(np.abs(cold.y)))
    np.testing.assert_allclose(warm.jac, cold.jac, rtol=0, atol=1e-9 * np.max(np.abs(cold.jac)))
