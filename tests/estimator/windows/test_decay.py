"""The weathercock mode's net decay rate a window reports: against the truth of simulated flights
and the envelope the epicycle measures in their rates, and what it makes of a positive damping
derivative (the lift's damping may still outweigh it)."""

from __future__ import annotations

import numpy as np
import pytest

from estimator import FlightData, FlightHistory, Model, Vehicle, fit, simulate
from estimator.windows.along import UNDAMPED_SIGMAS, mode_decay, summarise
from estimator.windows.epicycle import epicycle

VEHICLE = Vehicle(10.0, 0.5, 0.02, 0.1, 0.007853981633974483)
V, QBAR, SPIN = 100.0, 6000.0, 3.0
NOISE = {"q": 0.002, "r": 0.002, "ay": 0.02, "az": 0.02}


def true_decay(truth) -> float:
    """``-(M_q + Z_alpha / V) / 2`` of the truth, from the equations of motion's constants."""
    m_q = QBAR * VEHICLE.ref_area * VEHICLE.diameter ** 2 * truth["Cmq"] / (2 * V * VEHICLE.inertia_lateral)
    z_alpha = QBAR * VEHICLE.ref_area * truth["Cza"] / VEHICLE.mass
    return -(m_q + z_alpha / V) / 2


def flight(cmq, seed=2):
    """Two seconds of a slowly rolling vehicle swinging at 1.4 Hz, its lift damping near 0.9 1/s."""
    truth = {"Cza": -20.0, "Cma": -8.0, "Cmq": cmq}
    t = np.arange(400) * 5e-3
    sim = simulate(VEHICLE, FlightHistory.constant(V, QBAR, SPIN), truth, [], t, [0.5, 1.5, 0.1, -0.05],
                   noise=NOISE, seed=seed)
    return truth, FlightData(t, sim.y, sim.V, sim.qbar, sim.p, VEHICLE)


@pytest.mark.parametrize("cmq", [-100.0, 100.0, 300.0], ids=["damped", "lift-damped", "growing"])
def test_the_decay_is_the_truths_and_the_envelopes(cmq):
    truth, data = flight(cmq)
    model = Model([])
    result = fit(model, data, model.default_parameters())
    d, s = mode_decay(result, data)
    assert abs(d - true_decay(truth)) < 3 * s, (d, s, true_decay(truth))
    arms = epicycle(data)
    measured = -0.5 * (arms.decay[0] + arms.decay[1])       # the mean of the arms' rates
    assert measured == pytest.approx(true_decay(truth), abs=0.03), (measured, arms)


def test_a_positive_damping_derivative_says_whether_the_motion_grows():
    words = {}
    for cmq in (100.0, 300.0):
        truth, data = flight(cmq)
        model = Model([])
        w = summarise(fit(model, data, model.default_parameters()), data)
        d, s = w.derivatives["decay"]
        assert np.sign(d) == np.sign(true_decay(truth)) and abs(d) > UNDAMPED_SIGMAS * s
        (text,) = [x for x in w.warnings if x.startswith("damping derivative Cmq")]
        words[cmq] = text
    assert "would grow" not in words[100.0] and "keeps its amplitude" not in words[100.0]
    assert "would grow" in words[300.0] and "keeps its amplitude" not in words[300.0]


def test_a_sustained_oscillation_is_named_so():
    truth, data = flight(20.0 * 2 * VEHICLE.inertia_lateral / (VEHICLE.mass * VEHICLE.diameter ** 2))
    assert abs(true_decay(truth)) < 1e-9                    # the Cmq that cancels the lift's damping (Cza -20)
    model = Model([])
    w = summarise(fit(model, data, model.default_parameters()), data)
    d, s = w.derivatives["decay"]
    assert abs(d) < 3 * s
    (text,) = [x for x in w.warnings if x.startswith("damping derivative Cmq")]
    assert "keeps its amplitude" in text and "would grow" not in text
