"""A model that lacks a rate offset, fitted to a fast spinner, settles at the wrong stiffness; the
diagnosis then fits the candidates afresh and finds the offset at the true stiffness."""

import pytest
from helpers import decaying_flight, simulated

from estimator.diagnosis.afresh import afresh
from estimator.diagnosis.candidates import rank
from estimator.diagnosis.verdict import diagnose
from estimator.fitting.checks import missed_oscillation
from estimator.fitting.output_error import fit
from estimator.model.model import Model

OFFSET = {"gyro_bias_q": 2.0, "gyro_bias_r": -1.6}
"""A rate offset ten times the oscillation's amplitude, as on IREC's coast."""


@pytest.fixture(scope="module")
def collapsed():
    """1 s at 200 Hz of a rocket spinning at 100 rad/s with a large gyro offset; the base model's fit."""
    data, _, true = simulated(["gyro_bias"], OFFSET, flight=decaying_flight(duration=1.0, p=(100.0, 95.0)),
                              duration=1.0, rate=200.0, x0=(0.2, 0.5, 0.3, -0.1),
                              noise={"q": 0.02, "r": 0.02, "ay": 0.3, "az": 0.3}, seed=1)
    model = Model(())
    return model, data, true, fit(model, data)


@pytest.mark.xdist_group("afresh")
def test_the_base_fit_misses_the_oscillation_and_the_warm_refits_keep_its_stiffness(collapsed):
    """The premise: without the offset the best fit parks a mode near zero frequency to imitate it
    and puts the other far from the measured oscillation; a candidate refitted from there (warm)
    that also imitates the offset (the tilt, at a nearly constant spin) keeps that stiffness."""
    model, data, true, base = collapsed
    assert missed_oscillation(base, data)
    assert base.value("Cma") < 3 * true["Cma"]
    warm = {c.effect: c for c in rank(model, data, base, 60.0)}
    assert warm["gyro_tilt"].result.value("Cma") < 3 * true["Cma"]


@pytest.mark.xdist_group("afresh")
def test_fitted_afresh_the_offsets_are_found_at_the_true_stiffness(collapsed):
    model, data, true, base = collapsed
    seen = []
    d = diagnose(model, data, result=base, progress=seen.append)
    assert d.best.effect == "gyro_bias" and d.best.significant
    fresh = [p for p in seen if p.task == "afresh"]          # what a progress bar shows meanwhile
    assert fresh and [p.done for p in fresh] == list(range(1, fresh[0].total + 1))
    assert {"gyro_bias", "gyro_tilt"} <= {p.item for p in fresh}
    assert not {"gyro_dynamics", "gyro_delay", "cubic_stiffness"} & {p.item for p in fresh}
    found = {c.effect: c for c in d.candidates}
    for effect in ("gyro_bias", "gyro_tilt"):
        r = found[effect].result
        assert found[effect].significant
        assert abs(r.value("Cma") - true["Cma"]) < 0.02 * abs(true["Cma"]), (effect, r.value("Cma"))
        assert not missed_oscillation(r, data)
    b = found["gyro_bias"].result
    for name, value in OFFSET.items():
        assert abs(b.value(name) - value) < 3 * b.sigma(name)


@pytest.mark.xdist_group("afresh")
def test_a_fit_at_the_oscillation_keeps_its_candidates_as_they_are(collapsed):
    model, data, true, _ = collapsed
    good = fit(model.with_effect("gyro_bias"), data)
    assert not missed_oscillation(good, data)
    cands = rank(good.model, data, good, 60.0, effects=["trim"])
    assert afresh(good.model, data, good, cands, 60.0) is cands
