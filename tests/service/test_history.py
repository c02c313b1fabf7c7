"""``spinfit history`` on the bundled simulated flight: every window fitted, and its outputs read back."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from estimator.windows.along import plausibility
from recordings import bundled
from service.cli import main

ARGS = ["--window", "0.5", "--step", "0.5", "--effects", "trim,gyro_dynamics,accel_dynamics",
        "--fix", "accel_wn=400,accel_zeta=0.7", "--end", "2.0"]


def test_every_window_is_fitted_and_the_outputs_agree(tmp_path, capsys):
    rec = str(bundled("long_flight.mcap"))
    rc = main(["history", rec, *ARGS, "--json", "--workers", "1", "--csv", str(tmp_path / "h.csv"),
               "--plot", str(tmp_path / "h.png"), "--rrd", str(tmp_path / "h.rrd")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    windows = out["windows"]
    assert [round(w["start"], 3) for w in windows] == [0.0, 0.5, 1.0, 1.5]    # nothing skipped
    truth = {"Cma": -8.0, "Cza": -4.0}
    for w in windows:
        assert w["converged"] and w["warnings"] == []
        for k, v in truth.items():
            p = w["parameters"][k]
            assert abs(p["value"] / v - 1) < 2e-3 and p["sigma"] < 0.01 * abs(v), (k, p)
        assert abs(w["f_alpha_hz"] / w["f_measured_hz"] - 1) < 0.05
        assert w["derivatives"]["M_alpha"]["value"] < 0 and 1.0 < w["mach"] < 2.0
    assert out["summary"]["without_warning"] == 4
    rows = list(csv.DictReader(open(tmp_path / "h.csv")))
    assert len(rows) == 4 and float(rows[2]["Cma"]) == pytest.approx(windows[2]["parameters"]["Cma"]["value"])
    assert (tmp_path / "h.png").read_bytes()[:4] == b"\x89PNG"
    import rerun as rr   # noqa: F401  (the reader below needs the SDK)
    from rerun.chunk import RrdReader
    paths = set()
    for chunk in RrdReader(str(tmp_path / "h.rrd")).stream():
        paths.add(str(chunk.entity_path))
    assert {"/coefficients/Cma", "/frequency/f_alpha", "/frequency/f_measured", "/mach/Cma/values"} <= paths


def test_the_same_windows_on_two_workers(capsys):
    rec = str(bundled("long_flight.mcap"))
    assert main(["history", rec, *ARGS, "--json", "--workers", "1"]) == 0
    one = json.loads(capsys.readouterr().out)["windows"]
    assert main(["history", rec, *ARGS[:-2], "--end", "4.0", "--json", "--workers", "2"]) == 0
    two = json.loads(capsys.readouterr().out)["windows"]
    assert len(two) == 8
    for a, b in zip(one, two):                       # the first stretch is the same fits in the same order
        assert a["parameters"]["Cma"]["value"] == pytest.approx(b["parameters"]["Cma"]["value"], rel=1e-9)
    assert two[4]["start_kind"] == "cold"            # the second worker's stretch starts afresh


def test_physically_wrong_aerodynamics_warn_and_right_ones_do_not():
    from estimator import Model, fit
    from replay import read_recording
    data = read_recording(bundled("long_flight.mcap")).flight_data(end=0.5)
    model = Model(["trim"])
    good = fit(model, data, model.default_parameters())
    assert plausibility(good, 7.0, 7.0) == []
    at_bound = good.parameters.with_values({"Cmq": 1000.0, "Cm0": 1.0})
    from dataclasses import replace
    words = plausibility(replace(good, parameters=at_bound), 7.0, 5.0)
    assert any("damping derivative Cmq" in w and "at its bound" in w for w in words)
    assert any("trim coefficient Cm0" in w for w in words)
    assert any("from the measured 5 Hz" in w for w in words)
    unstable = replace(good, parameters=good.parameters.with_values({"Cma": 2.0}))
    assert any("not statically stable" in w for w in plausibility(unstable, None, 7.0))
    assert np.isfinite(good.value("Cma"))


def test_cycles_lengthen_the_windows_and_a_bad_count_is_one_line(capsys):
    rec = str(bundled("long_flight.mcap"))
    assert main(["history", rec, *ARGS, "--cycles", "5", "--json", "--workers", "1"]) == 0
    windows = json.loads(capsys.readouterr().out)["windows"]
    assert len(windows) == 4
    for k, w in enumerate(windows):                  # 0.5 s holds about 3.5 cycles of 7 Hz: lengthened to 5
        span = w["end"] - w["start"]
        assert span > 0.55 and span * w["f_measured_hz"] > 4.9, w
        assert 0.0 <= w["start"] and w["end"] <= 2.0                  # inside the data
        if k in (1, 2):                                                # centred where the grid put it
            assert abs(0.5 * (w["start"] + w["end"]) - (0.5 * k + 0.25)) < 0.01
        assert abs(w["f_alpha_hz"] / w["f_measured_hz"] - 1) < 0.05
    assert main(["history", rec, *ARGS, "--cycles", "0"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--cycles 0 must be positive" in err[0]
