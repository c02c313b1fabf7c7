"""``--method filter-error`` through the window policy, ``spinfit history``, ``spinfit diagnose``
and the service, on a turbulent flight simulated with its truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from service_support import get, serving, windows_done

from estimator import FlightData, FlightHistory, Model, Vehicle, WindowFitter, simulate, sliding_windows
from estimator.errors import DataError
from replay.recording import write_recording
from service.cli import main
from service.settings import Settings, SettingsError

VEHICLE = Vehicle(10.0, 0.5, 0.02, 0.1, 0.007853981633974483)
TRUTH = {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0, "gyro_wn": 150.0, "gyro_zeta": 0.6}
NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}
GUSTS = {"gust_sigma": 0.003, "gust_tau": 0.2}
MODEL = ["--effects", "gyro_dynamics", "--fix", "gyro_wn=150", "--fix", "gyro_zeta=0.6"]


pytestmark = pytest.mark.xdist_group("turbulent")    # one worker simulates the gusty flight once for all


@pytest.fixture(scope="module")
def turbulent(tmp_path_factory):
    """1.2 s at 1 kHz in gusts, constant conditions; the recording and its data."""
    t = np.arange(1200) * 1e-3
    flight = FlightHistory.constant(500.0, 1.0e5, 50.0)
    sim = simulate(VEHICLE, flight, TRUTH, ["gyro_dynamics"], t, [2.0, 6.0, 3.0, -1.0], noise=NOISE, seed=5,
                   turbulence=GUSTS)
    path = tmp_path_factory.mktemp("fe") / "gusts.mcap"
    ft = np.arange(121) / 100.0
    write_recording(path, t, sim.y, ft, np.column_stack([np.full(ft.size, 500.0), np.full(ft.size, 1.0e5),
                                                         np.full(ft.size, 50.0)]),
                    {"vehicle": VEHICLE.as_dict(), "instruments": {"gyro_wn": 150.0, "gyro_zeta": 0.6}})
    return path, FlightData(t, sim.y, sim.V, sim.qbar, sim.p, VEHICLE)


def test_the_window_policy_fits_each_window_by_filter_error_from_its_output_error_fit(turbulent):
    _, data = turbulent
    model = Model(["gyro_dynamics"])
    template = model.default_parameters().fixed("gyro_wn", 150.0).fixed("gyro_zeta", 0.6)
    fitter = WindowFitter(method="filter-error")
    fits = [fitter.fit(model, template, w) for w in sliding_windows(data, 0.6, 0.6)]
    assert [f.start.value for f in fits] == ["cold", "warm"]
    for f in fits:
        r = f.result
        assert r.method == "filter-error" and r.converged and f.fallback is None
        for n in ("Cma", "Cmq", "Cza"):
            assert abs(r.value(n) - TRUTH[n]) < 3 * r.sigma(n), (n, r.value(n), r.sigma(n))
    assert fitter.previous.result.method == "output-error"       # the next window starts from it
    with pytest.raises(DataError, match="recursive estimator updates output-error fits"):
        WindowFitter(estimator="recursive", method="filter-error")
    with pytest.raises(DataError, match="needs a linear model"):
        WindowFitter(method="filter-error").fit(Model(["cubic_stiffness"]), Model(["cubic_stiffness"])
                                                .default_parameters(), data.span(0.0, 0.6))


def test_history_by_filter_error_gives_sigmas_that_hold_the_truth(turbulent, capsys):
    path, _ = turbulent
    runs = {}
    for method in ("output-error", "filter-error"):
        assert main(["history", str(path), "--window", "0.6", "--step", "0.6", *MODEL, "--method", method,
                     "--workers", "1", "--json"]) == 0
        runs[method] = json.loads(capsys.readouterr().out)
    fe, oe = runs["filter-error"], runs["output-error"]
    assert fe["method"] == "filter-error" and len(fe["windows"]) == len(oe["windows"]) == 2
    for wf, wo in zip(fe["windows"], oe["windows"]):
        p = wf["parameters"]
        assert {"gust_variance", "gust_tau", "q_moment"} <= set(p)
        assert abs(p["Cmq"]["value"] - TRUTH["Cmq"]) < 3 * p["Cmq"]["sigma"]
        # output error takes the gusts for sensor noise: its sigma is several times too small
        assert p["Cma"]["sigma"] > 3 * wo["parameters"]["Cma"]["sigma"]


def test_the_service_fits_its_windows_by_filter_error(turbulent):
    path, _ = turbulent
    with pytest.raises(SettingsError, match="--estimator recursive updates output-error fits"):
        Settings(replay=str(path), method="filter-error", estimator="recursive")
    with pytest.raises(SettingsError, match="method 'kalman'"):
        Settings(replay=str(path), method="kalman")
    with pytest.raises(SettingsError, match="process noise wind: expected some of gusts, moment"):
        Settings(replay=str(path), method="filter-error", process_noise=("gusts", "wind"))
    settings = Settings(replay=str(path), speed=0.0, effects=("gyro_dynamics",), fix=("gyro_wn=150", "gyro_zeta=0.6"),
                        window=0.6, step=0.15, method="filter-error", process_noise=("gusts",), port=0)
    assert settings.estimator_used == "windows"          # auto would take the recursion at this overlap
    with serving(settings) as client:
        windows_done(client, expected=5)
        latest = get(client, "/coefficients/latest").json()
        ingest = get(client, "/ingest").json()
        diagnosis = get(client, "/diagnosis").json()
    assert ingest["windows"]["fitted"] == 5 and ingest["windows"]["failed"] == 0
    assert latest["method"] == "filter-error" and latest["start"] in ("warm", "cold")
    assert latest["parameters"]["gust_variance"]["value"] > 0
    assert latest["parameters"]["q_moment"]["value"] == 0.0          # not asked for: held at zero
    assert abs(latest["parameters"]["Cmq"]["value"] - TRUTH["Cmq"]) < 3 * latest["parameters"]["Cmq"]["sigma"]
    # the diagnosis of the newest window: from its output-error refit, by the service's method
    assert diagnosis["window"]["refitted"] and diagnosis["method"] == "filter-error"
    assert diagnosis["process_noise"]["process_noise"] == ["gusts"] and diagnosis["process_noise"]["significant"]


def test_history_estimates_only_the_process_noise_asked_for(turbulent, capsys):
    path, _ = turbulent
    assert main(["history", str(path), "--window", "0.6", "--step", "0.6", *MODEL, "--method", "filter-error",
                 "--process-noise", "gusts", "--workers", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["process_noise"] == ["gusts"]
    for w in out["windows"]:
        p = w["parameters"]
        assert p["q_moment"]["value"] == 0.0 and p["gust_variance"]["value"] > 0
        assert abs(p["Cmq"]["value"] - TRUTH["Cmq"]) < 3 * p["Cmq"]["sigma"]
    with pytest.raises(SystemExit) as exc:
        main(["fit", str(path), *MODEL, "--method", "filter-error", "--process-noise", "gusts,wind"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert "'gusts,wind': expected some of gusts, moment" in err


def test_spinfit_diagnose_by_filter_error_calls_the_gusts_process_noise(turbulent, capsys):
    path, _ = turbulent
    assert main(["diagnose", str(path), *MODEL, "--method", "filter-error", "--process-noise", "gusts",
                 "--workers", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    pn = out["process_noise"]
    assert out["method"] == "filter-error" and pn["process_noise"] == ["gusts"]
    assert pn["significant"] and pn["looks_like_process_noise"] and out["adequate"] is True
    assert "the misfit looks like process noise" in out["summary"]
    assert main(["diagnose", str(path), *MODEL, "--method", "filter-error", "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "by the filter-error likelihood (process noise: gusts, moment)" in text


@pytest.mark.parametrize("command", [["fit"], ["history", "--window", "0.6", "--step", "0.6"], ["diagnose"]])
def test_process_noise_without_filter_error_is_refused_not_ignored(turbulent, command, capsys):
    path, _ = turbulent
    with pytest.raises(SystemExit) as exc:
        main([command[0], str(path), *command[1:], *MODEL, "--process-noise", "gusts"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert err.startswith(f"spinfit {command[0]}: error: --process-noise needs --method filter-error")
