"""``spinfit batch`` on a real dask.distributed LocalCluster (two worker processes, shared by the
module's tests through ``--scheduler``), and once on the local cluster it starts itself (the
interrupted run)."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from estimator import Model, diagnose, fit, history
from recordings import bundled
from replay import load_scenario, read_recording, write_simulation
from service.cli import main
from service.options import setup

pytestmark = pytest.mark.xdist_group("dask")     # one xdist worker runs them all: one cluster

ROOT = Path(__file__).resolve().parents[2]
TABLE1 = str(bundled("scenarios/table1.json"))
MODEL = ["--effects", "trim,gyro_dynamics,accel_dynamics", "--fix", "gyro_wn,gyro_zeta,accel_wn,accel_zeta",
         "--fix", "Cmq=-20,Cy0=0,Cz0=0"]


@pytest.fixture(scope="module")
def scheduler():
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster:
        yield cluster.scheduler_address


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """Four Table 1 recordings, noise seeds 0 to 3."""
    folder = tmp_path_factory.mktemp("fleet")
    sc = load_scenario(TABLE1)
    paths = []
    for seed in range(4):
        path = folder / f"t1_seed{seed}.mcap"
        write_simulation(path, sc, sc.run(seed=seed, noisy=True), noisy=True)
        paths.append(str(path))
    return paths


def rows_of(path) -> list[dict]:
    return pq.read_table(path).to_pylist()


def test_a_batch_fit_gives_the_numbers_of_the_single_fits(fleet, scheduler, tmp_path, capsys):
    out = tmp_path / "fleet.parquet"
    assert main(["batch", "fit", *fleet, *MODEL, "-o", str(out), "--scheduler", scheduler]) == 0
    assert "4 computed now" in capsys.readouterr().out
    rows = {r["recording"]: r for r in rows_of(out)}
    assert set(rows) == set(fleet)
    workers = set()
    for path in fleet:
        rec = read_recording(path)
        s = setup("trim,gyro_dynamics,accel_dynamics", MODEL[3:4] + MODEL[5:6], None, None, rec.instruments())
        single = fit(s.model, rec.flight_data(), s.params)
        row = rows[path]
        assert row["error"] is None and row["converged"] == single.converged
        for name in single.free_names:
            assert row[name] == pytest.approx(single.value(name), rel=1e-12, abs=1e-15), name
            assert row[f"{name}_sigma"] == pytest.approx(single.sigma(name), rel=1e-9), name
        for c, stats in single.channels.items():
            assert row[f"rms_{c}"] == pytest.approx(stats.rms, rel=1e-12)
        assert "gyro_wn" not in row                  # fixed at the recording's own value
        assert abs(row["Cma"] / -1.1032 - 1) < 5 * row["Cma_sigma"] / 1.1032      # and it is right
        workers.add(row["worker"])
    assert len(workers) == 2                       # both worker processes took tasks
    # the bytes sent instead of the paths: the same numbers
    sent = tmp_path / "sent.parquet"
    assert main(["batch", "fit", *fleet[:2], *MODEL, "--send", "-o", str(sent), "--scheduler", scheduler]) == 0
    for row in rows_of(sent):
        assert row["Cma"] == rows[row["recording"]]["Cma"] and row["Cza"] == rows[row["recording"]]["Cza"]


def test_a_sweep_over_the_gyro_frequency_shows_the_standard_schemes_error_growing(scheduler, tmp_path, capsys):
    # Table 1: the fast body mode near 75 rad/s; the gyros swept from 1000 rad/s down to 100
    out = tmp_path / "sweep.parquet"
    wn = [100.0, 150.0, 200.0, 300.0, 1000.0]
    assert main(["batch", "simulate", TABLE1, "--noisy", "--seeds", "3", "--vary", "gyro_wn=" + ",".join(map(str, wn)),
                 "-o", str(out), "--scheduler", scheduler]) == 0
    rows = rows_of(out)
    assert len(rows) == 3 * len(wn) * 2 and all(r["error"] is None and r["converged"] for r in rows)

    def at(scheme, w, column):
        return np.array([r[column] for r in rows if r["scheme"] == scheme and r["swept_gyro_wn"] == w])

    bound = {w: at("instrument", w, "Cma_crb").mean() for w in wn}
    # the instrument scheme: at the noise level everywhere (rms error within twice the Cramer-Rao bound)
    for w in wn:
        rms = np.sqrt(np.mean(at("instrument", w, "Cma_error") ** 2))
        assert rms < 2 * bound[w], (w, rms, bound[w])
    # the standard scheme: its bias grows as the gyros slow towards the motion, far above the bound
    bias = [abs(at("standard", w, "Cma_error").mean()) / bound[w] for w in wn]
    assert bias[0] > 4 and bias[-1] < 1, bias
    assert bias[0] > bias[1] > bias[2] > bias[3], bias
    # the report: the same figures, and the plot
    capsys.readouterr()
    assert main(["batch", "report", str(out), "--plot", str(tmp_path / "sweep.png"), "--coefficients", "Cma"]) == 0
    table = capsys.readouterr().out
    line = next(l for l in table.splitlines() if l.split()[:2] == ["100", "standard"])
    assert float(line.split()[4]) == pytest.approx(100 * at("standard", 100.0, "Cma_error").mean() / 1.1032, abs=1e-3)
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"


def test_a_recording_that_fails_to_load_becomes_an_error_row(fleet, scheduler, tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a recording at all")
    gone = str(tmp_path / "gone.mcap")
    out = tmp_path / "errors.parquet"
    args = ["batch", "fit", fleet[0], str(bad), gone, *MODEL, "-o", str(out), "--scheduler", scheduler]
    assert main(args) == 3
    assert "2 tasks with an error row" in capsys.readouterr().out
    assert main(["batch", "report", str(out), "--json"]) == 3
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["rows"]) == 1 and len(doc["failed"]) == 2
    rows = {r["recording"]: r for r in rows_of(out)}
    assert rows[str(bad)]["error"] == "RecordingError: not an MCAP file (bad magic bytes)"
    assert "No such file" in rows[gone]["error"] and rows[gone]["Cma"] is None
    assert rows[fleet[0]]["error"] is None and rows[fleet[0]]["converged"]
    first = {k: r["run"] for k, r in rows.items()}
    # the bad file mended: --retry-errors computes the two error rows again, and only them
    shutil.copy(fleet[1], bad)
    assert main([*args, "--retry-errors"]) == 3                   # gone.mcap is still gone
    rows = {r["recording"]: r for r in rows_of(out)}
    assert len(rows) == 3 and rows[fleet[0]]["run"] == first[fleet[0]]
    assert rows[str(bad)]["error"] is None and rows[str(bad)]["run"] != first[str(bad)]
    assert rows[str(bad)]["Cma"] == pytest.approx(-1.1032, rel=1e-3)
    assert main(["batch", "report", str(out)]) == 3
    report = capsys.readouterr().out
    assert f"failed: {gone}: RecordingError" in report and "t1_seed0.mcap" in report


def test_an_interrupted_run_resumes_without_computing_anything_twice(scheduler, tmp_path):
    out = tmp_path / "resume.parquet"
    # enough tasks that the interruption lands mid-run even on a loaded machine (the rows reach disk
    # a second at a time: with a dozen quick tasks the run could end before the first part)
    seeds = 30
    total = 2 * seeds
    argv = ["batch", "simulate", TABLE1, "--noisy", "--seeds", str(seeds), "--vary", "gyro_wn=150,300", "--schemes",
            "instrument", "-o", str(out)]
    # Ctrl-C on a terminal: SIGINT to the whole process group (the command and its local cluster)
    p = subprocess.Popen([sys.executable, "-m", "service.cli", *argv], cwd=ROOT, start_new_session=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parts = Path(f"{out}.parts")
    deadline = time.monotonic() + 120
    while not (parts.is_dir() and any(parts.glob("part-*.parquet"))):
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "run the same command again" in err, err
    assert not parts.exists()                           # merged into the table
    before = rows_of(out)
    done = {r["task"] for r in before}
    assert 0 < len(done) < total and len(before) == len(done), len(done)
    # the rerun (on the shared cluster) computes the rest and only the rest
    assert main([*argv, "--scheduler", scheduler]) == 0
    after = rows_of(out)
    assert len(after) == total and len({r["task"] for r in after}) == total
    runs = {r["run"] for r in before}
    assert len(runs) == 1
    again = [r for r in after if r["run"] not in runs]
    assert len(again) == total - len(done)
    assert {r["task"]: r["Cma"] for r in after if r["run"] in runs} == {r["task"]: r["Cma"] for r in before}


def test_a_batch_history_is_the_history_of_each_recording(scheduler, tmp_path):
    rec = str(bundled("long_flight.mcap"))
    out = tmp_path / "history.parquet"
    opts = ["--effects", "trim,gyro_dynamics,accel_dynamics", "--fix", "accel_wn=400,accel_zeta=0.7", "--end", "1.5"]
    assert main(["batch", "history", rec, *opts, "--window", "0.5", "--step", "0.5", "--cycles", "5",
                 "-o", str(out), "--scheduler", scheduler]) == 0
    rows = sorted(rows_of(out), key=lambda r: r["start"])
    model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    s = setup("trim,gyro_dynamics,accel_dynamics", ["accel_wn=400,accel_zeta=0.7"], None, None,
              read_recording(rec).instruments())
    windows = history(model, s.params, read_recording(rec).flight_data(end=1.5), 0.5, 0.5, cycles=5)
    assert [r["start"] for r in rows] == [w.start for w in windows]
    assert [r["end"] for r in rows] == [w.end for w in windows] and windows[1].end - windows[1].start > 0.55
    for r, w in zip(rows, windows):
        assert r["start_kind"] == w.start_kind and r["warnings"] == "; ".join(w.warnings)
        for name, (value, sigma, _) in w.parameters.items():
            assert r[name] == pytest.approx(value, rel=1e-9) and r[f"{name}_sigma"] == pytest.approx(sigma, rel=1e-6)
        assert r["f_alpha_hz"] == pytest.approx(w.f_alpha_hz) and r["mach"] == pytest.approx(w.mach)
        assert r["rms_q"] < 1.1 * 0.01                   # the window's residuals at the gyros' noise


def test_a_batch_diagnosis_gives_the_verdict_of_the_single_one(scheduler, tmp_path):
    rec = str(bundled("table1_noisy.mcap"))
    out = tmp_path / "diagnose.parquet"
    assert main(["batch", "diagnose", rec, "--effects", "trim", "--fix", "Cmq=-20,Cy0=0,Cz0=0", "-o", str(out),
                 "--scheduler", scheduler]) == 0
    (row,) = rows_of(out)
    s = setup("trim", ["Cmq=-20,Cy0=0,Cz0=0"], None, None, read_recording(rec).instruments())
    d = diagnose(s.model, read_recording(rec).flight_data(), s.params)
    assert row["best_effect"] == d.best.effect == "gyro_dynamics" and row["adequate"] is False
    assert row["verdict"] == d.summary and row["best_delta_bic"] == pytest.approx(d.best.delta_bic, rel=1e-9)


GUSTS_MODEL = ["--effects", "gyro_dynamics", "--fix", "gyro_wn=150", "--fix", "gyro_zeta=0.6"]


@pytest.fixture(scope="module")
def gusts(tmp_path_factory):
    """0.6 s in gusts (the turbulent flight of test_filter_error_service.py, shorter), gyros modelled."""
    from estimator import FlightHistory, Vehicle, simulate
    from replay.recording import write_recording
    vehicle = Vehicle(10.0, 0.5, 0.02, 0.1, 0.007853981633974483)
    t = np.arange(600) * 1e-3
    sim = simulate(vehicle, FlightHistory.constant(500.0, 1.0e5, 50.0),
                   {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0, "gyro_wn": 150.0, "gyro_zeta": 0.6}, ["gyro_dynamics"], t,
                   [2.0, 6.0, 3.0, -1.0], noise={"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}, seed=5,
                   turbulence={"gust_sigma": 0.003, "gust_tau": 0.2})
    rec = tmp_path_factory.mktemp("gusts") / "gusts.mcap"
    ft = np.arange(61) / 100.0
    write_recording(rec, t, sim.y, ft, np.column_stack([np.full(ft.size, 500.0), np.full(ft.size, 1.0e5),
                                                        np.full(ft.size, 50.0)]),
                    {"vehicle": vehicle.as_dict(), "instruments": {"gyro_wn": 150.0, "gyro_zeta": 0.6}})
    return rec


def test_a_batch_filter_error_fit_estimates_only_the_process_noise_asked_for(gusts, scheduler, tmp_path, capsys):
    rec, model = gusts, GUSTS_MODEL
    out = str(tmp_path / "fe.parquet")
    assert main(["batch", "fit", str(rec), *model, "--method", "filter-error", "--process-noise", "gusts",
                 "-o", out, "--scheduler", scheduler]) == 0
    (row,) = rows_of(out)
    r = read_recording(str(rec))
    s = setup("gyro_dynamics", ["gyro_wn=150", "gyro_zeta=0.6"], None, None, r.instruments())
    single = fit(s.model, r.flight_data(), s.params, method="filter-error", process_noise=("gusts",))
    assert row["method"] == "filter-error" and row["q_moment"] == 0.0 and row["gust_variance"] > 0
    for name in ("Cma", "Cmq", "gust_variance"):
        assert row[name] == pytest.approx(single.value(name), rel=1e-9), name
    assert abs(row["Cmq"] + 20.0) < 3 * row["Cmq_sigma"]
    # the same file with the other kind: other options, refused
    capsys.readouterr()
    assert main(["batch", "fit", str(rec), *model, "--method", "filter-error", "--process-noise", "moment",
                 "-o", out, "--scheduler", scheduler]) == 1
    assert "options.process_noise differ" in capsys.readouterr().err


def test_a_batch_diagnosis_by_filter_error_calls_gusts_process_noise(gusts, scheduler, tmp_path):
    # output error takes the gusts for a missing effect; the filter-error diagnosis for what they are
    out = str(tmp_path / "fe-diagnose.parquet")
    assert main(["batch", "diagnose", str(gusts), *GUSTS_MODEL, "--method", "filter-error", "--max-refits", "4",
                 "-o", out, "--scheduler", scheduler]) == 0
    (row,) = rows_of(out)
    r = read_recording(str(gusts))
    s = setup("gyro_dynamics", ["gyro_wn=150", "gyro_zeta=0.6"], None, None, r.instruments())
    single = diagnose(s.model, r.flight_data(), s.params, max_refits=4, method="filter-error")
    assert row["verdict"] == single.summary and "gusts" in row["verdict"]
    assert row["best_effect"] is None and single.best is None
    assert diagnose(s.model, r.flight_data(), s.params, max_refits=4).best is not None     # output error's


def test_bad_options_fail_in_one_line_before_any_cluster(tmp_path, capsys):
    out = str(tmp_path / "x.parquet")
    cases = [
        (["batch", "simulate", TABLE1, "--vary", "gyro_wm=1:2:3", "-o", out], "--vary gyro_wm: no such number"),
        (["batch", "simulate", TABLE1, "--vary", "q=1,2", "-o", out], "write one of noise_sigma.q, noisy_variant_sigma.q"),
        (["batch", "simulate", TABLE1, "--vary", "gyro_wn=1:2:1", "-o", out], "STEPS must be at least 2"),
        (["batch", "simulate", TABLE1, "--method", "least-squares", "-o", out], "--method 'least-squares'"),
        (["batch", "fit", TABLE1, "--fix", "Cmx", "-o", out], "--fix Cmx: no such parameter"),
        (["batch", "fit", TABLE1, "-o", TABLE1], "is one of the inputs"),
        (["batch", "fit", TABLE1, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1", "-o", out], "--workers sizes"),
    ]
    for argv, message in cases:
        assert main(argv) != 0, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (argv, err)


def test_a_results_file_of_other_options_is_refused(fleet, scheduler, tmp_path, capsys):
    out = str(tmp_path / "one.parquet")
    assert main(["batch", "fit", fleet[0], *MODEL, "-o", out, "--scheduler", scheduler]) == 0
    capsys.readouterr()
    assert main(["batch", "fit", fleet[0], "--effects", "trim", "-o", out, "--scheduler", scheduler]) == 1
    err = capsys.readouterr().err.strip()
    assert "other options (options.effects, options.fix differ)" in err and "\n" not in err
    assert main(["batch", "report", str(tmp_path / "none.parquet")]) == 1
    assert "no such results file" in capsys.readouterr().err


def test_the_store_keeps_every_rows_columns_and_the_last_run_of_each_task(tmp_path):
    from service.batch import ResultStore
    store = ResultStore(tmp_path / "r.parquet", {"command": "fit"})
    store.add([{"task": "a", "row": 0, "run": "1", "error": "RecordingError: bad"}])
    store.add([{"task": "b", "row": 0, "run": "1", "error": None, "Cma": -1.1, "Cma_sigma": 0.01}])
    store.flush()
    store.add([{"task": "a", "row": 0, "run": "2", "error": None, "Cma": -1.2, "Cma_sigma": 0.02}])
    table = store.merge()
    rows = {r["task"]: r for r in table.to_pylist()}
    assert table.num_rows == 2 and rows["b"]["Cma"] == -1.1
    assert rows["a"] == {"task": "a", "row": 0, "run": "2", "error": None, "Cma": -1.2, "Cma_sigma": 0.02}
    assert ResultStore(tmp_path / "r.parquet", {"command": "fit"}).done() == {"a", "b"}
