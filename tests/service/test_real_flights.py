"""The two real flights, where their logs are at hand (``$SPINFIT_REAL_DIR``, by default the
``real`` folder of the shared directory beside the repository): imported with their presets,
the coast found, every window of the coast fitted.  The logs are never copied into the project."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from estimator.windows.along import FREQUENCY_MISMATCH, UNDAMPED_SIGMAS
from service.cli import main

ROOT = Path(__file__).resolve().parents[2]
REAL = Path(os.environ.get("SPINFIT_REAL_DIR", ROOT.parent / "shared" / "real"))
IREC = REAL / "issuiuc-irec2023" / "irec_2023_easymega.csv"
PSAS = [REAL / "psas-launch12" / "L12_adis16405_819Hz_decoded.csv",
        REAL / "psas-launch12" / "2015-07-19_ARTS2_Flight_Data_Interpreted_Data.csv"]
VEHICLES = {   # assumed constants (docs/vehicle-file.md)
    "irec": {"mass": 30.0, "inertia_lateral": 30.0, "inertia_roll": 0.17, "diameter": 0.157, "ref_area": 0.019359279329255},
    "psas": {"mass": 27.0, "inertia_lateral": 24.0, "inertia_roll": 0.12, "diameter": 0.14, "ref_area": 0.015393804002589986},
}
HISTORY = ["--window", "2", "--step", "2", "--cycles", "2", "--effects", "gyro_bias,accel_bias", "--fix", "Cmq=-1000", "--json"]

pytestmark = pytest.mark.slow


def need(paths):
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"the real flight logs are not here ({missing[0]}): set SPINFIT_REAL_DIR to a copy")


def imported(tmp_path, name, capsys):
    vehicle = tmp_path / f"{name}.json"
    vehicle.write_text(json.dumps(VEHICLES[name]))
    out = tmp_path / f"{name}.mcap"
    files = [IREC] if name == "irec" else PSAS
    extra = ["--preset", "altos"] if name == "irec" else ["--preset", "psas-adis16405", "--site-elevation", "1389"]
    assert main(["import", "csv", *map(str, files), *extra, "--vehicle", str(vehicle), "-o", str(out)]) == 0
    return out, capsys.readouterr().err


def check_history(windows):
    """Issue 20's test: ``f_alpha`` within 5 % of the measured frequency in at least 80 % of the
    coast windows, and the static moment stable in every window without a warning."""
    agree = [w for w in windows if w["f_alpha_hz"] and w["f_measured_hz"]
             and abs(w["f_alpha_hz"] / w["f_measured_hz"] - 1) <= 0.05]
    clean = [w for w in windows if not w["warnings"]]
    assert all(w["parameters"] for w in windows)                         # every window fitted
    assert len(agree) >= 0.8 * len(windows), [(w["start"], w["f_alpha_hz"], w["f_measured_hz"]) for w in windows]
    assert clean and all(w["parameters"]["Cma"]["value"] < 0 for w in clean)
    mismatched = [w for w in windows if w["f_alpha_hz"] and w["f_measured_hz"]
                  and abs(w["f_alpha_hz"] / w["f_measured_hz"] - 1) > FREQUENCY_MISMATCH]
    assert all(any("f_alpha" in x for x in w["warnings"]) for w in mismatched)
    return agree, clean


def test_the_irec_log_imports_with_its_preset_and_every_coast_window_is_fitted(tmp_path, capsys):
    need([IREC])
    path, err = imported(tmp_path, "irec", capsys)
    assert "162 rows repeat the time stamp before" in err
    assert "coast: 5.950 - 40.370 s, from the logger's state column" in err
    assert "axes: consistent" in err
    assert main(["history", str(path), *HISTORY, "--end", "34"]) == 0
    windows = json.loads(capsys.readouterr().out)["windows"]
    assert len(windows) == 14
    check_history(windows)
    # the base model parks a mode at zero frequency to imitate the rate offsets and misses the
    # oscillation; diagnosed afresh, auto finds the accelerometer's radius and an offset of the
    # rates, and ends with a mode at the measured oscillation
    assert main(["diagnose", str(path), "--start", "24", "--end", "26", "--auto", "--json"]) == 0
    steps = json.loads(capsys.readouterr().out)["steps"]
    added = [s["added"] for s in steps[1:]]
    assert added[0] == "accel_radial_offset" and {"gyro_tilt", "gyro_bias"} & set(added[1:]), added
    rates = [s["rms"]["q"] + s["rms"]["r"] for s in steps]
    assert rates[-1] < 0.5 * rates[1]
    assert "no mode of the fitted vehicle" not in steps[-1]["summary"]


def test_the_psas_logs_import_with_their_preset_and_the_coast_windows_are_fitted(tmp_path, capsys):
    need(PSAS)
    path, err = imported(tmp_path, "psas", capsys)
    assert "1 gap longer than 3.1 ms" in err and "coast: 5.880 - 30.600 s" in err
    assert main(["history", str(path), *HISTORY, "--start", "8", "--end", "24"]) == 0
    windows = json.loads(capsys.readouterr().out)["windows"]
    assert len(windows) == 8
    check_history(windows)


def test_psas_s_sustained_swing_is_named_so_by_filter_error(tmp_path, capsys):
    """Issue 21: from 14 s PSAS's swing keeps its amplitude.  Filter error runs ``Cmq`` positive
    there (it cancels the lift's damping); each such window's warning gives the mode's net decay,
    which is within ``UNDAMPED_SIGMAS`` of zero, and does not say the motion would grow: the lift
    still damps it at ``Cmq`` = +1000."""
    need(PSAS)
    vehicle = tmp_path / "psas.json"
    vehicle.write_text(json.dumps(VEHICLES["psas"]))
    path = tmp_path / "psas8.mcap"
    assert main(["import", "csv", *map(str, PSAS), "--preset", "psas-adis16405", "--site-elevation", "1389",
                 "--decimate", "8", "--vehicle", str(vehicle), "-o", str(path)]) == 0
    capsys.readouterr()
    assert main(["history", str(path), "--window", "2", "--step", "2", "--effects", "gyro_bias,accel_bias",
                 "--method", "filter-error", "--start", "16", "--end", "22", "--json"]) == 0
    windows = json.loads(capsys.readouterr().out)["windows"]
    assert len(windows) == 3
    for w in windows:
        assert w["parameters"]["Cmq"]["value"] > 0, w["start"]
        decay = w["derivatives"]["decay"]
        assert abs(decay["value"]) <= UNDAMPED_SIGMAS * decay["sigma"], (w["start"], decay)
        (text,) = [x for x in w["warnings"] if x.startswith("damping derivative Cmq")]
        assert "keeps its amplitude" in text and "would grow" not in text, text
