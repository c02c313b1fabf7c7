"""The diagnosis by the filter-error likelihood: turbulence alone is called process noise where
output error would add an effect; a hidden effect under turbulence is still found; auto stops or
goes accordingly (the command line: tests/service/test_filter_error_service.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimator import FlightData, FlightHistory, Model, Vehicle, auto, diagnose, simulate
from estimator.errors import DataError

VEHICLE = Vehicle(10.0, 0.5, 0.02, 0.1, 0.007853981633974483)
AERO = {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0}
NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}
GUSTS = {"gust_sigma": 0.003, "gust_tau": 0.2}
BIAS = {"gyro_bias_q": 0.05, "gyro_bias_r": -0.04}     # 5 and 4 times the gyro noise


def _flight(effects=(), truth=None, seed=3):
    t = np.arange(600) * 1e-3
    sim = simulate(VEHICLE, FlightHistory.constant(500.0, 1.0e5, 50.0), {**AERO, **(truth or {})}, list(effects), t,
                   [2.0, 6.0, 3.0, -1.0], noise=NOISE, seed=seed, turbulence=GUSTS)
    return FlightData(t, sim.y, sim.V, sim.qbar, sim.p, VEHICLE)


@pytest.fixture(scope="module")
def gusts_only():
    return _flight()


def test_turbulence_alone_is_process_noise_where_output_error_adds_an_effect(gusts_only):
    oe = diagnose(Model([]), gusts_only)
    fe = diagnose(Model([]), gusts_only, method="filter-error")
    # output error takes the gusts' response for a missing effect: a false alarm
    assert oe.best is not None and not oe.adequate
    assert fe.method == "filter-error" and fe.process_noise.significant and fe.process_noise.result.converged
    assert fe.process_noise.looks_like_process_noise and fe.best is None and fe.adequate
    # output error's significant candidates were each judged again, and none survives
    assert {c.effect for c in fe.process_noise.candidates} == {c.effect for c in oe.candidates if c.significant}
    assert not any(c.significant for c in fe.process_noise.candidates)
    # the residuals are shaped by the model's own dynamics: the filter's innovations are white
    for ch, (before, after) in fe.process_noise.independence.items():
        assert before < 0.2 and after > 0.8, ch
    assert "the misfit looks like process noise, not a missing effect" in fe.summary
    assert "dBIC" in fe.report() and "by the filter-error likelihood" in fe.report()
    out = json.loads(json.dumps(fe.to_dict()))
    assert out["method"] == "filter-error" and out["process_noise"]["looks_like_process_noise"] is True


def test_a_hidden_effect_under_turbulence_is_still_found():
    data = _flight(["gyro_bias"], BIAS)
    d = diagnose(Model([]), data, method="filter-error")
    pn = d.process_noise
    assert pn.significant and pn.best is not None and not d.adequate
    assert d.best.effect == pn.best.effect and d.best.result.method == "output-error"   # auto refits from it
    found = {c.effect for c in pn.candidates if c.significant}
    assert "gyro_bias" in found
    # where the bias is absent (the same gusts and noise), gyro_bias is not significant
    clean = diagnose(Model([]), _flight(), method="filter-error", candidates=["gyro_bias"])
    assert not any(c.significant for c in clean.process_noise.candidates)
    assert "still explains it" in d.summary


def test_auto_by_filter_error_stops_at_process_noise(gusts_only):
    oe_steps = auto(Model([]), gusts_only, max_steps=1)
    fe_steps = auto(Model([]), gusts_only, max_steps=1, method="filter-error")
    assert oe_steps[-1].added is not None                     # output error adds an effect
    assert len(fe_steps) == 1 and fe_steps[0].diagnosis.adequate   # filter error adds none


def test_the_filter_error_diagnosis_refuses_what_it_cannot_fit(gusts_only):
    with pytest.raises(DataError, match="method 'kalman'"):
        diagnose(Model([]), gusts_only, method="kalman")
    with pytest.raises(DataError, match="linear model"):
        diagnose(Model(["cubic_stiffness"]), gusts_only, method="filter-error")



def test_a_filter_error_fit_that_does_not_converge_judges_nothing(gusts_only, monkeypatch):
    """One Fisher-scoring step cannot converge: the verdict says so and keeps output error's."""
    import estimator.diagnosis.process_noise as check
    from estimator.fitting.filter_error import fit_filter_error

    oe = diagnose(Model([]), gusts_only)
    monkeypatch.setattr(check, "fit_filter_error", lambda *a, **k: fit_filter_error(*a, **k, max_iterations=1))
    d = diagnose(Model([]), gusts_only, method="filter-error")
    assert not d.process_noise.result.converged and not d.process_noise.significant
    assert "did not converge" in d.summary and "cannot weigh process noise" in d.summary
    assert d.adequate == oe.adequate and d.best.effect == oe.best.effect
