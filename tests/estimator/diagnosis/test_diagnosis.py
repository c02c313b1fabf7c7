"""Model discovery on data with a hidden effect (the independent simulator's truth)."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from helpers import ROCKET, SHELL, decaying_flight, simulated

from estimator.diagnosis.loop import auto
from estimator.diagnosis.verdict import diagnose
from estimator.model import effects as catalog
from estimator.model.model import Model

NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}
SIGMA = np.array([NOISE[c] for c in ("q", "r", "ay", "az")])

CONFIGS = {
    # vehicle, flight, coefficients, initial state
    "rocket": (ROCKET, decaying_flight(), {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0}, (2.0, 6.0, 3.0, -1.0)),
    "slow rocket": (ROCKET, decaying_flight(V=(350.0, 310.0), qbar=(70e3, 52e3), p=(30.0, 36.0)),
                    {"Cza": -6.0, "Cma": -12.0, "Cmq": -60.0}, (-1.0, 4.0, 2.0, 1.5)),
    "shell": (SHELL, decaying_flight(V=(800.0, 770.0), qbar=(320e3, 295e3), p=(100.0, 96.0)),
              {"Cza": -1.4468, "Cma": -1.1032, "Cmq": -20.0}, (0.0, 10.0, -10.0, 0.0)),
}

HIDDEN = {   # effect: (config, true values) -- vehicles, conditions and sizes vary
    "trim": ("slow rocket", {"Cy0": -0.002, "Cz0": 0.001, "Cm0": 0.004, "Cn0": -0.003}),
    "magnus": ("rocket", {"Cnpa": 8.0, "Cypa": 5.0}),
    "cubic_stiffness": ("rocket", {"Cma3": -300.0}),
    "gyro_dynamics": ("shell", {"gyro_wn": 200.0, "gyro_zeta": 0.7}),
    "accel_dynamics": ("rocket", {"accel_wn": 300.0, "accel_zeta": 0.7}),
    "gyro_bias": ("slow rocket", {"gyro_bias_q": 0.02, "gyro_bias_r": -0.015}),
    "accel_bias": ("shell", {"accel_bias_y": 0.6, "accel_bias_z": -0.4}),
    "gyro_delay": ("slow rocket", {"gyro_delay": 0.004}),
    "accel_delay": ("rocket", {"accel_delay": 0.0015}),
    "accel_lever_arm": ("slow rocket", {"accel_x": 0.3}),
    "gyro_misalignment": ("shell", {"gyro_roll_misalign": 0.04}),
    "accel_misalignment": ("rocket", {"accel_roll_misalign": -0.03}),
}
NOT_IDENTIFIABLE = ("gyro_scale", "accel_scale")   # a scale factor hides in the coefficients
LIKE_BIAS = ("accel_radial_offset", "gyro_tilt")   # on a short span of nearly constant spin: a bias (test_effects.py)


def test_every_catalog_effect_is_covered():
    assert set(HIDDEN) | set(NOT_IDENTIFIABLE) | set(LIKE_BIAS) == set(catalog.names())


def _data(effects, values, config, seed=21, duration=0.5):
    """Simulate ``config`` with the hidden effect (a name) or effects (a tuple of names)."""
    vehicle, flight, truth, x0 = CONFIGS[config]
    effects = (effects,) if isinstance(effects, str) else tuple(effects)
    return simulated(effects, values, vehicle=vehicle, flight=flight, truth=truth, x0=x0,
                     duration=duration, noise=NOISE, seed=seed)


@pytest.mark.slow
@pytest.mark.parametrize("effect", HIDDEN)
def test_a_hidden_effect_is_found_and_adding_it_reaches_the_noise_floor(effect):
    config, values = HIDDEN[effect]
    data, _, true = _data(effect, values, config)
    d = diagnose(Model(()), data)
    first = d.candidates[0]
    assert first.significant
    assert effect == first.effect or effect in first.equivalent_to, \
        (effect, [(c.effect, round(c.delta_bic), c.equivalent_to) for c in d.candidates[:4]])
    assert not d.adequate
    hidden = next(c for c in d.candidates if c.effect == effect)
    assert hidden.significant
    rms = np.array(list(hidden.rms_after.values()))
    assert np.all(rms < 1.1 * SIGMA), rms / SIGMA
    r = hidden.result
    for k in ("Cza", "Cma", "Cmq", *values):
        assert abs(r.value(k) - true[k]) < 3.5 * r.sigma(k), (k, r.value(k), true[k], r.sigma(k))


@pytest.mark.slow
@pytest.mark.parametrize("effect", NOT_IDENTIFIABLE)
def test_a_scale_factor_error_hides_in_the_coefficients_and_is_not_claimed(effect):
    values = {effect: 0.04}
    data, _, true = _data(effect, values, "rocket", duration=0.4)
    d = diagnose(Model(()), data)
    cand = next(c for c in d.candidates if c.effect == effect)
    # the base model absorbs it: no candidate is claimed, the scale factor is flagged
    assert not any(c.significant for c in d.candidates)
    assert effect in cand.unidentified
    assert all(ch.rms < 1.1 * s for ch, s in zip(d.analysis.channels.values(), SIGMA))


@pytest.mark.slow
def test_relative_roll_of_gyros_and_accelerometers_is_reported_as_equivalent():
    data, _, _ = _data("gyro_misalignment", {"gyro_roll_misalign": 0.04}, "rocket", duration=0.4)
    d = diagnose(Model(()), data)
    first = d.candidates[0]
    pair = {"gyro_misalignment", "accel_misalignment"}
    assert {first.effect, *first.equivalent_to} >= pair
    assert "cannot tell them apart" in d.summary


@pytest.mark.slow
def test_bias_and_trim_are_equivalent_at_constant_spin_and_dynamic_pressure():
    from estimator.data import FlightHistory
    vehicle, _, truth, x0 = CONFIGS["rocket"]
    data, _, _ = simulated(("gyro_bias",), {"gyro_bias_q": 0.02, "gyro_bias_r": -0.015},
                           flight=FlightHistory.constant(600.0, 160e3, 60.0), duration=0.4,
                           noise=NOISE, seed=3, truth=truth, x0=x0)
    d = diagnose(Model(()), data)
    first = d.candidates[0]
    assert {first.effect, *first.equivalent_to} >= {"gyro_bias", "trim"}
    assert "cannot tell them apart" in d.summary


@pytest.mark.slow
def test_the_words_say_what_the_evidence_is():
    data, _, _ = _data("gyro_dynamics", {"gyro_wn": 130.0, "gyro_zeta": 0.6}, "rocket", duration=0.4)
    d = diagnose(Model(()), data)
    assert "the gyros (q, r) lag the model by" in d.summary and "fast mode" in d.summary
    assert "gyro_dynamics explains it" in d.summary
    assert re.search(r"gyro_wn = 1[23]\d\.?\d* ± ", d.summary), d.summary
    lag = d.analysis.gain("fast", "q").phase_deg
    assert -90 < lag < -20         # a 130 rad/s gyro near a ~100 rad/s mode lags by tens of degrees
    data, _, _ = _data("accel_bias", {"accel_bias_y": 0.6, "accel_bias_z": -0.4}, "rocket", duration=0.4)
    d = diagnose(Model(()), data)
    assert re.search(r"ay has a constant offset of 0\.[56]\d* m/s\^2 \(\d+ sigma\)", d.summary), d.summary


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8))
def test_a_complete_model_on_noisy_data_is_adequate(seed):
    effects = ("trim", "gyro_dynamics")
    values = {"Cm0": 0.003, "Cn0": -0.002, "gyro_wn": 150.0, "gyro_zeta": 0.6}
    config = ("rocket", "slow rocket")[seed % 2]
    data, _, _ = _data(effects, values, config, seed=100 + seed, duration=0.3)
    d = diagnose(Model(effects), data)
    assert d.adequate, [(c.effect, round(c.delta_bic, 1)) for c in d.candidates[:3]]
    assert "the model is adequate" in d.summary


@pytest.mark.slow
def test_auto_finds_two_hidden_effects_one_after_the_other():
    values = {"gyro_wn": 140.0, "gyro_zeta": 0.65, "accel_bias_y": 0.4, "accel_bias_z": -0.3}
    data, _, _ = _data(("gyro_dynamics", "accel_bias"), values, "rocket", seed=9, duration=0.4)
    truth = CONFIGS["rocket"][2]
    steps = auto(Model(()), data)
    assert [s.added for s in steps] == [None, "gyro_dynamics", "accel_bias"]
    rms = np.array([list(s.rms.values()) for s in steps])
    assert np.all(rms[-1] < 1.1 * SIGMA)
    assert rms[0].sum() / SIGMA.sum() > rms[1].sum() / SIGMA.sum() > rms[2].sum() / SIGMA.sum()
    final = steps[-1].diagnosis
    assert final.adequate and steps[-1].stopped is None
    for k, v in {**values, **truth}.items():
        assert abs(final.result.value(k) - v) < 3.5 * final.result.sigma(k), k


SHORT_FLIGHT = {
    "name": "hidden", "vehicle": ROCKET.as_dict(),
    "flight": {"t": [0.0, 0.6], "V": [600.0, 540.0], "qbar": [160000.0, 130000.0], "p": [60.0, 52.0]},
    "sample_rate_hz": 1000.0, "duration_s": 0.3,
    "initial_state": {"v0": 2.0, "w0": 6.0, "q0": 3.0, "r0": -1.0},
    "truth": {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0},
    "noise_sigma": NOISE,
}
"""A short flight for the CLI tests: its hidden effects are added by :func:`recorded`."""

GYRO_LAG = {"gyro_dynamics": {"gyro_wn": 140.0, "gyro_zeta": 0.65}}


def program(*args) -> subprocess.CompletedProcess:
    """The real program, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "service.cli", *map(str, args)], capture_output=True, text=True)


def recorded(folder, effects):
    """:data:`SHORT_FLIGHT` with the hidden ``effects``, simulated by ``spinfit simulate`` into ``folder``."""
    (folder / "s.json").write_text(json.dumps({**SHORT_FLIGHT, "effects": effects}))
    p = program("simulate", folder / "s.json", "-o", folder / "s.mcap")
    assert p.returncode == 0, p.stderr
    return folder / "s.mcap"


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    """Two hidden effects: the gyros' lag and an accelerometer bias."""
    return recorded(tmp_path_factory.mktemp("hidden"),
                    {**GYRO_LAG, "accel_bias": {"accel_bias_y": 0.4, "accel_bias_z": -0.3}})


@pytest.mark.slow
def test_cli_diagnose_json_ranks_the_hidden_effects(hidden):
    p = program("diagnose", hidden, "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["adequate"] is False and isinstance(doc["summary"], str)
    assert {"rms", "noise_floor", "fit_percent"} <= doc["channels"]["q"].keys()
    best = doc["candidates"][0]
    assert {"effect", "significant", "delta_bic", "parameters", "rms_after", "equivalent_to"} <= best.keys()
    assert best["effect"] == "gyro_dynamics" and best["significant"]
    doc = json.loads(program("diagnose", hidden, "--effects", "gyro_dynamics", "--json").stdout)
    first = doc["candidates"][0]
    assert "accel_bias" in [first["effect"], *first["equivalent_to"]]


@pytest.mark.slow
def test_cli_auto_json_and_rrd_with_progress_on_a_terminal(hidden, tmp_path):
    import fcntl
    import os
    import struct
    import termios
    master, slave = os.openpty()                  # stderr on a real terminal, stdout on a pipe
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))   # 120 columns
    p = subprocess.Popen([sys.executable, "-m", "service.cli", "diagnose", str(hidden), "--auto", "--json",
                          "--rrd", str(tmp_path / "steps.rrd")], stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    tty = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:                           # the terminal's other side closed
            break
        if not chunk:
            break
        tty += chunk
    out = p.stdout.read()
    assert p.wait() == 0
    os.close(master)
    doc = json.loads(out)                         # one object, nothing else on stdout
    assert [s["added"] for s in doc["steps"]] == [None, "gyro_dynamics", "accel_bias"]
    assert all({"effects", "rms", "added"} <= s.keys() for s in doc["steps"])
    assert doc["adequate"] is True
    text = tty.decode(errors="replace")           # the progress went to the terminal
    assert "step 0: screening candidates" in text and "step 0: refitting candidates" in text
    assert "step 1: screening candidates" in text and "gyro_dynamics" in text
    # the Rerun file holds measured, model and residual of every step: the residual falls in it
    import rerun.chunk
    series = {}
    for chunk in rerun.chunk.RrdReader(str(tmp_path / "steps.rrd")).stream():
        batch = chunk.to_record_batch()
        for col in batch.schema.names:
            if col.endswith("Scalars:scalars"):
                vals = np.concatenate([np.ravel(v) for v in batch.column(col).to_pylist() if v is not None])
                series.setdefault(str(chunk.entity_path), []).append(vals)
    for k, step in enumerate(doc["steps"]):
        resid = np.concatenate(series[f"/steps/{k}/q/residual"])
        assert np.sqrt(np.mean(resid ** 2)) == pytest.approx(step["rms"]["q"], rel=1e-6)
    assert "/steps/2/az/model" in series and "/channels/az/measured" in series


def test_cli_auto_limits_and_bad_options(hidden, capsys):
    from service.cli import main
    assert main(["diagnose", str(hidden), "--auto", "--max-steps", "0"]) == 1
    capsys.readouterr()
    # a refit budget of none: the run stops at the start and adds nothing on a partial ranking
    assert main(["diagnose", str(hidden), "--auto", "--max-refits", "0", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [s["added"] for s in doc["steps"]] == [None] and doc["adequate"] is False
    assert "budget of 0 refits" in doc["stopped"] and doc["steps"][0]["stopped"] == doc["stopped"]
    cands = doc["final"]["candidates"]
    assert not any(c["refitted"] for c in cands)
    assert any(c["error"] == "not tried: the budget of 0 refits was spent" for c in cands)
    assert all(c["error"] is None or c["error"].startswith("not tried") for c in cands)
    assert "refit budget was spent" in doc["final"]["summary"]
    # a wall-clock limit is a separate option, and the result says it was cut
    assert main(["diagnose", str(hidden), "--auto", "--time-limit", "1e-6", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [s["added"] for s in doc["steps"]] == [None] and "cut by the time limit" in doc["stopped"]
    for bad in (("--time-limit", "0"), ("--max-refits", "-1"), ("--workers", "0"), ("--budget", "5")):
        try:                                      # the wall-clock --budget is gone
            code = main(["diagnose", str(hidden), *bad])
        except SystemExit as exc:
            code = exc.code
        err = capsys.readouterr().err
        assert code != 0 and len(err.strip().splitlines()) == 1 and bad[0] in err, (bad, err)


def test_delay_starts_stay_inside_their_bounds_for_a_slow_mode():
    from estimator.diagnosis.candidates import nonlinear_starts
    for effect in ("gyro_delay", "accel_delay"):
        hi = catalog.REGISTRY[effect].parameters[0].bounds[1]
        for lag in (None, -30.0):
            for start in nonlinear_starts(effect, 0.2, lag):        # a 0.03 Hz fast mode
                assert all(0 <= v <= hi for v in start.values())


@pytest.mark.slow
def test_the_effect_that_removes_most_of_the_misfit_ranks_first():
    # a large gyro lag and a small trim (the bundled long flight's case): adding the lag alone
    # leaves the trim's structure behind (few independent residual samples), adding the trim alone
    # cleans its small share; the lag must still come first, as it explains far more
    values = {"gyro_wn": 150.0, "gyro_zeta": 0.6, "Cm0": 0.002, "Cn0": -0.0015}
    data, _, _ = _data(("gyro_dynamics", "trim"), values, "rocket", seed=5, duration=0.5)
    d = diagnose(Model(()), data)
    sig = [c for c in d.candidates if c.significant]
    assert sig[0].effect == "gyro_dynamics", [(c.effect, c.delta_bic, c.explained) for c in sig]
    assert sig[0].explained == max(c.explained for c in sig)


def test_between_equivalent_explanations_the_fewest_and_least_flexible_parameters_win():
    from estimator.diagnosis.candidates import Candidate
    from estimator.diagnosis.loop import choose

    def cand(effect, dof):
        return Candidate(effect, None, 100.0, dof, 0.0, -50.0, True)

    # an accelerometer resonance and an accelerometer offset, both two parameters: the offset
    assert choose([cand("accel_dynamics", 2), cand("accel_bias", 2)]).effect == "accel_bias"
    # a one-parameter delay against a two-parameter instrument: the delay
    assert choose([cand("gyro_dynamics", 2), cand("gyro_delay", 1)]).effect == "gyro_delay"
    # a bias and a trim: the bias (two parameters against four)
    assert choose([cand("trim", 4), cand("gyro_bias", 2)]).effect == "gyro_bias"


@pytest.mark.slow
def test_cli_auto_ends_with_the_final_models_fit_and_shows_no_bar_off_a_terminal(tmp_path):
    p = program("diagnose", recorded(tmp_path, GYRO_LAG), "--auto")
    assert p.returncode == 0, p.stderr
    assert "screening" not in p.stderr and "refitting" not in p.stderr
    tail = p.stdout.split("the final model's fit:\n")[1].splitlines()
    assert tail[0] == "model: base + gyro_dynamics"
    rows = {line.split()[0]: line.split() for line in tail if line[:1].isalpha() and len(line.split()) > 3}
    assert abs(float(rows["gyro_wn"][1]) - 140.0) < 3 * float(rows["gyro_wn"][2])
    assert abs(float(rows["Cma"][1]) + 8.0) < 3.5 * float(rows["Cma"][2])
