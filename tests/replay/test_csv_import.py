"""``spinfit import csv``: synthetic logs in every unit and mapping, back to the simulated truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import ROCKET, ROCKET_TRUTH, X0

from estimator.atmosphere import at_altitude, at_pressure
from estimator.data import FlightHistory
from estimator.simulation.simulator import simulate
from replay.csv_import import FileMap, check_times, import_csv, read_table
from replay.errors import RecordingError
from replay.recording import read_recording
from service.cli import main

DEG = math.pi / 180
G0 = 9.80665
FT = 0.3048
SITE = 1200.0


def flight(duration=3.0, rate=500.0, seed=1):
    """A simulated spinning coast: conditions from a climbing altitude and a falling speed."""
    t = np.arange(int(duration * rate)) / rate
    knots = np.linspace(0, duration, 61)
    h = 3000.0 + 150.0 * knots                      # m above sea level
    V = 420.0 - 30.0 * knots
    qbar = 0.5 * at_altitude(h).density * V ** 2
    p = 40.0 - 4.0 * knots
    hist = FlightHistory(knots, V, qbar, p)
    sim = simulate(ROCKET, hist, ROCKET_TRUTH, [], t, X0, noise={"q": 0.005, "r": 0.005, "ay": 0.05, "az": 0.05},
                   seed=seed)
    return sim, hist, knots, h


def write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(f"{v:.10g}" if isinstance(v, float) else str(v)
                                                                   for v in r) for r in rows) + "\n")
    return path


def imu_rows(sim, t_scale=1.0, rate_scale=1.0, acc_scale=1.0, signs=(1, 1, 1, 1)):
    return [[float(sim.t[k] / t_scale), float(signs[0] * sim.y[k, 0] / rate_scale),
             float(signs[1] * sim.y[k, 1] / rate_scale), float(sim.p[k] / rate_scale),
             float(signs[2] * sim.y[k, 2] / acc_scale), float(signs[3] * sim.y[k, 3] / acc_scale)]
            for k in range(sim.t.size)]


@pytest.mark.parametrize("units", [
    {"t": ("ms", 1e-3), "rate": ("deg/s", DEG), "acc": ("g", G0)},
    {"t": ("us", 1e-6), "rate": ("rad/s", 1.0), "acc": ("m/s^2", 1.0)},
    {"t": ("s", 1.0), "rate": ("deg/s", DEG), "acc": ("m/s^2", 1.0)},
])
def test_a_log_in_other_units_and_columns_comes_back_in_si_on_the_logs_time_base(tmp_path, units):
    sim, hist, knots, h = flight()
    tu, tf = units["t"]
    ru, rf = units["rate"]
    au, af = units["acc"]
    # the log's own names, another order, an extra column the device adds, the yaw axis reversed
    rows = imu_rows(sim, tf, rf, af, signs=(1, -1, 1, 1))
    V = np.interp(sim.t, knots, hist.V)
    alt = np.interp(sim.t, knots, h)
    rows = [[r[0], 7, r[2], r[1], r[4], r[3], r[5], V[k], alt[k]] for k, r in enumerate(rows)]
    path = write_csv(tmp_path / "log.csv", ["time", "temp", "wz", "wy", "fy", "wx", "fz", "vel", "alt"], rows)
    fmap = FileMap.parse("t=time,q=wy,r=-wz,p=wx,ay=fy,az=fz,V=vel,h=alt",
                         {"t": tu, "q": ru, "r": ru, "p": ru, "ay": au, "az": au})
    out = import_csv([path], [fmap], start=0.5, end=2.5)
    assert out.axes.verdict == "consistent" and not out.axes.wrong
    inside = (sim.t >= 0.5 - 1e-9) & (sim.t <= 2.5 + 1e-9)
    assert np.allclose(out.imu_t, sim.t[inside], rtol=0, atol=1e-9)        # the log's time base
    assert np.allclose(out.imu, sim.y[inside], rtol=1e-8, atol=1e-9)
    V_true, qbar_true, p_true = hist.at(out.flight_t)
    assert np.allclose(out.flight[:, 0], V_true, rtol=1e-9)
    assert np.allclose(out.flight[:, 1], qbar_true, rtol=2e-4)             # the ISA at the interpolated altitude
    assert np.abs(out.flight[:, 2] - p_true).max() < 0.05                  # low-passed roll gyro
    sound = at_altitude(np.interp(out.flight_t, knots, h)).speed_of_sound
    assert np.allclose(out.mach, V_true / sound, rtol=1e-6)
    rec = read_recording(out.write(tmp_path / "out.mcap", ROCKET))
    assert rec.vehicle() == ROCKET and rec.imu_t[0] == pytest.approx(0.5)
    assert rec.metadata["source"]["map"].startswith("t=time,q=wy,r=-wz")


def test_a_second_logger_joins_on_time_with_feet_and_a_site_elevation_or_a_pressure(tmp_path):
    sim, hist, knots, h = flight()
    imu = write_csv(tmp_path / "imu.csv", ["t", "gy", "gz", "gx", "ay", "az"], imu_rows(sim))
    slow = np.arange(0, 3.0, 0.02)                                   # a 50 Hz logger
    agl = (np.interp(slow, knots, h) - SITE) / FT
    cond = write_csv(tmp_path / "arts.csv", ["MET", "Vel", "pAlt"],
                     [[float(s), float(np.interp(s, knots, hist.V) / FT), float(a)] for s, a in zip(slow, agl)])
    maps = [FileMap.parse("t=t,q=gy,r=gz,p=gx,ay=ay,az=az"), FileMap.parse("t=MET,V=Vel,h_agl=pAlt", "V=ft/s,h_agl=ft")]
    with pytest.raises(RecordingError, match="--site-elevation"):
        import_csv([imu, cond], maps, start=0.2, end=2.8)
    out = import_csv([imu, cond], maps, site_elevation=SITE, start=0.2, end=2.8)
    V_true, qbar_true, _ = hist.at(out.flight_t)
    assert np.allclose(out.flight[:, 0], V_true, rtol=1e-9)
    assert np.allclose(out.flight[:, 1], qbar_true, rtol=2e-3)
    # static pressure in hPa instead of an altitude
    P = at_altitude(np.interp(slow, knots, h)).pressure / 100.0
    cond = write_csv(tmp_path / "baro.csv", ["MET", "Vel", "P"],
                     [[float(s), float(np.interp(s, knots, hist.V)), float(v)] for s, v in zip(slow, P)])
    out = import_csv([imu, cond], [maps[0], FileMap.parse("t=MET,V=Vel,P=P", "P=hPa")], start=0.2, end=2.8)
    assert np.allclose(out.flight[:, 1], qbar_true, rtol=2e-3)
    assert np.allclose(at_pressure([at_altitude([4000.0]).pressure[0]]).altitude, 4000.0, atol=0.01)


def test_a_left_handed_export_is_detected_and_refused_with_the_fix(tmp_path):
    sim, hist, knots, h = flight()
    V = np.interp(sim.t, knots, hist.V)
    alt = np.interp(sim.t, knots, h)
    rows = [r + [V[k], alt[k]] for k, r in enumerate(imu_rows(sim, signs=(1, -1, -1, 1)))]  # y mirrored
    path = write_csv(tmp_path / "mirrored.csv", ["t", "pitch", "yaw", "roll", "acc_y", "acc_z", "v", "h"], rows)
    fmap = FileMap.parse("t=t,q=pitch,r=yaw,p=roll,ay=acc_y,az=acc_z,V=v,h=h")
    with pytest.raises(RecordingError, match=r"left-handed .*p=-roll .*r=-yaw,ay=-acc_y"):
        import_csv([path], [fmap], start=0.2, end=2.8)
    # the fix it names makes the axes consistent; --accept-axes writes them as they are
    fixed = FileMap.parse("t=t,q=pitch,r=-yaw,p=roll,ay=-acc_y,az=acc_z,V=v,h=h")
    assert import_csv([path], [fixed], start=0.2, end=2.8).axes.verdict == "consistent"
    rc = main(["import", "csv", str(path), "--map", "t=t,q=pitch,r=yaw,p=roll,ay=acc_y,az=acc_z,V=v,h=h",
               "--start", "0.2", "--end", "2.8", "-o", str(tmp_path / "x.mcap")])
    assert rc == 1 and not (tmp_path / "x.mcap").exists()
    assert main(["import", "csv", str(path), "--map", "t=t,q=pitch,r=yaw,p=roll,ay=acc_y,az=acc_z,V=v,h=h",
                 "--start", "0.2", "--end", "2.8", "--accept-axes", "-o", str(tmp_path / "x.mcap")]) == 0
    assert read_recording(tmp_path / "x.mcap").metadata["source"]["axes"] == "left-handed"


def test_swapped_accelerometers_are_detected(tmp_path):
    sim, hist, knots, h = flight()
    V = np.interp(sim.t, knots, hist.V)
    alt = np.interp(sim.t, knots, h)
    rows = [r + [V[k], alt[k]] for k, r in enumerate(imu_rows(sim))]
    path = write_csv(tmp_path / "log.csv", ["t", "q", "r", "p", "ay", "az", "v", "h"], rows)
    with pytest.raises(RecordingError, match="swapped"):
        import_csv([path], [FileMap.parse("t=t,q=q,r=r,p=p,ay=az,az=ay,V=v,h=h")], start=0.2, end=2.8)


def test_duplicates_and_backward_stamps_are_dropped_and_gaps_kept_as_gaps(tmp_path, capsys):
    sim, hist, knots, h = flight()
    V = np.interp(sim.t, knots, hist.V)
    alt = np.interp(sim.t, knots, h)
    rows = [r + [V[k], alt[k]] for k, r in enumerate(imu_rows(sim))]
    gap = slice(700, 740)                                      # 80 ms missing
    kept = [r for k, r in enumerate(rows) if not gap.start <= k < gap.stop]
    kept.insert(300, list(kept[299]))                            # a row written twice
    kept.insert(500, [kept[450][0]] + kept[499][1:])             # a stamp that steps back
    kept.append(["0.9,1"])                                       # a cut last row
    path = write_csv(tmp_path / "log.csv", ["t", "q", "r", "p", "ay", "az", "v", "h"], kept)
    table = read_table(path)
    assert len(table.rows) == len(kept) - 1 and "dropped (a cut row)" in table.notes[0]
    check = check_times(table.numbers("t"), table.rows)
    assert (check.duplicates, check.identical, check.backward) == (1, 1, 1)
    assert len(check.gaps) == 1 and check.gaps[0][1] == pytest.approx(0.082, abs=1e-9)
    rc = main(["import", "csv", str(path), "--map", "t=t,q=q,r=r,p=p,ay=ay,az=az,V=v,h=h", "--start", "0.2",
               "--end", "2.8", "-o", str(tmp_path / "out.mcap")])
    err = capsys.readouterr().err
    assert rc == 0
    assert "1 rows repeat the time stamp before (1 of them identical" in err
    assert "1 rows step back in time: dropped" in err and "1 gap longer than" in err
    rec = read_recording(tmp_path / "out.mcap")
    t = rec.imu_t
    assert np.all(np.diff(t) > 0) and np.diff(t).max() == pytest.approx(0.082, abs=1e-9)   # not interpolated
    inside = (sim.t >= 0.2 - 1e-9) & (sim.t <= 2.8 + 1e-9) & ~((np.arange(sim.t.size) >= 700) & (np.arange(sim.t.size) < 740))
    assert np.allclose(t, sim.t[inside], atol=1e-9) and np.allclose(rec.imu, sim.y[inside], atol=1e-9)


def test_the_coast_is_found_from_a_state_column_or_from_burnout_to_apogee(tmp_path):
    t = np.arange(-1.0, 40.0, 0.01)
    boost = t < 4.0
    ax = np.where(boost, 90.0, -12.0)
    alt = 1400.0 + np.where(t < 0, 0, np.where(t < 30, 300 * t - 5 * t ** 2, 4500 - 50 * (t - 30)))
    V = np.where(t < 0, 0.0, np.maximum(400.0 - 13 * t, 1.0))
    state = np.where(t < 0, "pad", np.where(boost, "boost", np.where(t < 30.0, "coast", "drogue")))
    rng = np.random.default_rng(0)
    rows = [[float(t[k]), float(rng.normal() * 0.01), float(rng.normal() * 0.01), 5.0, 0.0, 0.0,
             float(ax[k]), float(V[k]), float(alt[k]), str(state[k])] for k in range(t.size)]
    path = write_csv(tmp_path / "log.csv", ["time", "q", "r", "p", "ay", "az", "ax", "v", "h", "state_name"], rows)
    by_state = import_csv([path], [FileMap.parse("t=time,q=q,r=r,p=p,ay=ay,az=az,V=v,h=h,state=state_name")],
                          check_axes=False)
    assert by_state.coast == pytest.approx((4.0, 29.99)) and by_state.imu_t[0] == pytest.approx(4.0)
    by_physics = import_csv([path], [FileMap.parse("t=time,q=q,r=r,p=p,ay=ay,az=az,ax=ax,V=v,h=h")],
                            check_axes=False)
    assert by_physics.coast[0] == pytest.approx(4.0, abs=0.1) and by_physics.coast[1] == pytest.approx(30.0, abs=0.02)
    with pytest.raises(RecordingError, match="cannot find the coast"):
        import_csv([path], [FileMap.parse("t=time,q=q,r=r,p=p,ay=ay,az=az,V=v,h=h")], check_axes=False)
    assert import_csv([path], [FileMap.parse("t=time,q=q,r=r,p=p,ay=ay,az=az,V=v,h=h")], start=10, end=12,
                      check_axes=False).span == (10, 12)


@pytest.mark.parametrize("argv, words", [
    (["--map", "t=time,q=gyro"], "must map r, ay, az, p"),
    (["--map", "t=t,q=nope,r=r,ay=ay,az=az,p=p,V=v,h=h"], "has no column 'nope'; its columns are t, q"),
    (["--map", "t=t,q=q,r=r,ay=ay,az=az,p=p,V=v,h=h", "--units", "q=furlong"], "unknown unit"),
    (["--map", "t=t,q=q,r=r,ay=ay,az=az,p=p,V=v,h=h", "--units", "q=g"], "q is a rate, g a acceleration"),
    (["--map", "t=t,q=q,r=r,ay=ay,az=az,p=p,h=h"], "no speed"),
    (["--preset", "altos"], "has no column 'time'"),
])
def test_bad_mappings_get_one_line_naming_the_problem(tmp_path, capsys, argv, words):
    path = write_csv(tmp_path / "log.csv", ["t", "q", "r", "p", "ay", "az", "v", "h"],
                     [[k * 0.01, 0.0, 0.0, 1.0, 0.0, 0.0, 100.0, 1000.0] for k in range(50)])
    assert main(["import", "csv", str(path), *argv, "-o", str(tmp_path / "o.mcap")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err


def test_list_presets_shows_each_mapping(capsys):
    assert main(["import", "csv", "--list-presets"]) == 0
    out = capsys.readouterr().out
    assert "altos:" in out and "psas-adis16405:" in out
    assert "--map t=time,q=gyro_pitch,r=-gyro_yaw,p=gyro_roll,ay=-accel_y" in out
    assert "--map2 t=MET,V=Vel,h_agl=pAlt --units2 t=s,V=ft/s,h_agl=ft" in out


def test_decimate_writes_every_nth_sample_low_passed_near_the_new_nyquist(tmp_path, capsys):
    """A 1 kHz log with a 150 Hz vibration on the gyros, decimated 5x to 200 Hz (cut at 80 Hz): the
    recording holds the motion at 200 Hz, the vibration gone and the noise cut to the band kept;
    a factor below 1 is refused in one line."""
    sim, hist, knots, h = flight(rate=1000.0)
    rows = imu_rows(sim)
    vib = 0.2 * np.sin(2 * np.pi * 150.0 * sim.t)
    V = np.interp(sim.t, knots, hist.V)
    alt = np.interp(sim.t, knots, h)
    rows = [r[:1] + [r[1] + float(vib[k])] + r[2:] + [float(V[k]), float(alt[k])] for k, r in enumerate(rows)]
    path = write_csv(tmp_path / "log.csv", ["t", "gy", "gz", "gx", "ay", "az", "v", "h"], rows)
    argv = ["import", "csv", str(path), "--map", "t=t,q=gy,r=gz,p=gx,ay=ay,az=az,V=v,h=h", "--start", "0.5",
            "--end", "2.5", "--accept-axes", "-o", str(tmp_path / "d.mcap")]
    assert main(argv + ["--decimate", "5"]) == 0
    assert "IMU decimated 5x, low-passed first at 80 Hz" in capsys.readouterr().err
    rec = read_recording(tmp_path / "d.mcap")
    assert rec.metadata["source"]["decimate"].startswith("5 (anti-alias low-pass at 80 Hz)")
    data = rec.flight_data(vehicle=ROCKET)
    assert np.allclose(np.diff(data.t), 5e-3, atol=1e-9) and data.t[0] == pytest.approx(0.5)
    clean = simulate(ROCKET, hist, ROCKET_TRUTH, [], sim.t, X0)             # the same coast without noise
    err = data.y - clean.y[np.round(data.t * 1000.0).astype(int)]
    # the vibration (0.2 rad/s, 1.9 times the cut) is gone; the noise left is the band's share of it
    assert np.all(np.abs(err[:, :2].std(axis=0) / (0.005 * np.sqrt(0.8 / 5)) - 1) < 0.15)
    assert main(argv + ["--decimate", "0"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "decimation factor 0" in err[0], err
