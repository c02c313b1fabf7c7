"""Real flight logs -> spinfit recordings (MCAP), for ``real_flights.py``.

The logs live outside the repository (``/work/shared/real/``, or the folder
named by ``SPINFIT_REAL_DIR``); they have no licence, so nothing read from
them is ever written inside the repository: the recordings are written to a
temporary folder by the caller.

Conventions (physics.md): body axes x forward, y right, z down, rates by the
right-hand rule, SI units.  The lateral channels are ``q, r, ay, az``; the
flight conditions ``V, qbar, p``.  The accelerometers' lateral readings are
written as they are (specific force, nothing subtracted): a radial or axial
offset of the unit from the centre of mass is for the estimator's effects
(``accel_bias``, ``accel_lever_arm``) to find.

Vehicle constants are ASSUMED (none is published with the logs).  The fit
is invariant to them except through ``Ix/I``: with a different mass,
inertia, diameter or area the fitted ``Cza, Cma, Cmq`` rescale exactly, and
the dimensional derivatives ``Z_alpha = qbar S Cza / m``,
``M_alpha = qbar S d Cma / I`` and ``M_q = qbar S d^2 Cmq / (2 V I)`` do not
change.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.signal import butter, sosfiltfilt

from replay.recording import RecordingWriter

REAL_DIR = Path(os.environ.get("SPINFIT_REAL_DIR", "/work/shared/real"))
PSAS_IMU = "psas-launch12/L12_adis16405_819Hz_decoded.csv"
PSAS_ARTS2 = "psas-launch12/2015-07-19_ARTS2_Flight_Data_Interpreted_Data.csv"
IREC_LOG = "issuiuc-irec2023/irec_2023_easymega.csv"

FT = 0.3048
DEG = math.pi / 180.0
G0 = 9.80665

# --- International Standard Atmosphere (troposphere and lower stratosphere) ---------------


def isa(h_asl):
    """ISA temperature (K), pressure (Pa), density (kg/m^3), speed of sound (m/s).

    Valid below 20 km geopotential altitude (``h_asl`` in metres above sea level).
    """
    h = np.asarray(h_asl, dtype=float)
    R, gamma, L, T0, p0 = 287.05287, 1.4, 0.0065, 288.15, 101325.0
    T11, p11 = T0 - L * 11000.0, p0 * (1 - L * 11000.0 / T0) ** (G0 / (R * L))
    T = np.where(h < 11000.0, T0 - L * h, T11)
    p = np.where(h < 11000.0, p0 * (np.maximum(T, 1.0) / T0) ** (G0 / (R * L)),
                 p11 * np.exp(-G0 * (h - 11000.0) / (R * T11)))
    rho = p / (R * T)
    return T, p, rho, np.sqrt(gamma * R * T)


# --- what a converted flight holds ------------------------------------------------------


@dataclass
class Flight:
    """One flight, converted to body axes and SI units."""

    name: str
    title: str
    imu_t: np.ndarray                 # (N,)
    imu: np.ndarray                   # (N, 4): q, r, ay, az
    flight_t: np.ndarray              # (M,)
    flight: np.ndarray                # (M, 3): V, qbar, p
    altitude_asl: np.ndarray          # (M,) m, at flight_t
    mach: np.ndarray                  # (M,)
    vehicle: dict                     # the ASSUMED constants written to the recording
    axes: str                         # how the body axes were formed
    notes: list = field(default_factory=list)

    def condition(self, a: float, b: float) -> dict:
        """Mean flight conditions over ``[a, b]`` and how much they vary."""
        m = (self.flight_t >= a) & (self.flight_t <= b)
        V, qbar, p = self.flight[m].T
        return {"V": float(V.mean()), "qbar": float(qbar.mean()), "p": float(p.mean()),
                "p_range": float(np.ptp(p)), "qbar_change": float(np.ptp(qbar) / qbar.mean()),
                "mach": float(self.mach[m].mean()), "h": float(self.altitude_asl[m].mean())}

    def write(self, path) -> Path:
        """The recording, through the project's own writer."""
        meta = {"vehicle": self.vehicle,
                "source": {"flight": self.title, "converter": "benchmarks/_real_logs.py",
                           "axes": self.axes, "vehicle_constants": "assumed, not measured"}}
        with RecordingWriter(path, meta) as w:
            w.add_arrays(self.imu_t, self.imu, self.flight_t, self.flight)
        return Path(path)


def available() -> list[str]:
    """The flights whose logs are present."""
    out = []
    if (REAL_DIR / PSAS_IMU).is_file() and (REAL_DIR / PSAS_ARTS2).is_file():
        out.append("psas")
    if (REAL_DIR / IREC_LOG).is_file():
        out.append("irec")
    return out


def _ascent(V, floor=1.0):
    """Mask of the contiguous samples from the first ``V > floor`` to the last before apogee."""
    up = V > floor
    first = int(np.argmax(up))
    after = ~up[first:]
    last = first + int(np.argmax(after)) if after.any() else V.size
    out = np.zeros(V.size, dtype=bool)
    out[first:last] = True
    return out


def _lowpass(t, y, cutoff_hz):
    fs = 1.0 / float(np.median(np.diff(t)))
    sos = butter(2, cutoff_hz / (0.5 * fs), output="sos")
    return sosfiltfilt(sos, y)


# --- PSAS Launch 12 ---------------------------------------------------------------------

PSAS_SITE_ASL = 1389.0      # m, README
PSAS_VEHICLE = {
    # ASSUMED (LV2.3 coast): liftoff 34 kg (README) less about 7 kg of propellant of the
    # CTI N2501 (from the rocket equation with the logged 364 m/s at burnout);
    # a 5.5 in (0.14 m) airframe about 3.3 m long, I = m L^2 / 12; Ix of a thin tube.
    "mass": 27.0, "inertia_lateral": 24.0, "inertia_roll": 0.12,
    "diameter": 0.14, "ref_area": math.pi * 0.14 ** 2 / 4,
}


def load_psas(flip_handedness: bool = False, flight_rate: float = 100.0) -> Flight:
    """PSAS Launch 12: ADIS16405 at ~819 Hz, ARTS2 speed and altitude at 50 Hz.

    Axes: the ADIS16405's own right-handed triad, x along the roll axis
    (``acc_x`` reads +9.8 m/s^2 on the pad: x points up the rail, forward);
    y, z are the sensor's y, z.  ``q = gyro_y``, ``r = gyro_z``,
    ``ay = acc_y``, ``az = acc_z``, ``p = gyro_x``.  ``flip_handedness``
    writes the mirror image (``p -> -p``; the same as flipping one lateral
    axis), to test the convention against the data.
    """
    a = np.genfromtxt(REAL_DIR / PSAS_IMU, delimiter=",", names=True)
    b = np.genfromtxt(REAL_DIR / PSAS_ARTS2, delimiter=",", skip_header=2)
    t = a["t_s"]
    keep = np.concatenate([[True], np.diff(t) > 0]) & (t >= 0)
    a, t = a[keep], t[keep]
    imu = np.column_stack([a["gyro_y_dps"] * DEG, a["gyro_z_dps"] * DEG,
                           a["acc_y_mps2"], a["acc_z_mps2"]])
    roll = a["gyro_x_dps"] * DEG
    # ARTS2: MET (s), acceleration (g), speed (ft/s, integrated), integrated altitude (ft),
    # barometric altitude AGL (ft).  The baro reads ~150 m low through Mach 1 (5-10 s) and
    # is noisy (30-50 m); the integrated altitude is smooth but drifts (+175 m at apogee).
    # Altitude: the integrated one scaled to the baro at apogee.
    tb, Vb, ialt, palt = b[:, 0], b[:, 2] * FT, b[:, 3] * FT, b[:, 4] * FT
    i_apo = int(np.argmax(ialt))
    near = slice(max(i_apo - 50, 0), i_apo + 50)
    scale = float(np.mean(palt[near]) / np.mean(ialt[near]))
    h_agl = ialt * scale
    ft = np.arange(0.0, tb[-1], 1.0 / flight_rate)
    V = np.interp(ft, tb, Vb)
    h = PSAS_SITE_ASL + np.interp(ft, tb, h_agl)
    T, _, rho, sound = isa(h)
    qbar = 0.5 * rho * V ** 2
    p = np.interp(ft, t, _lowpass(t, roll, 20.0))
    if flip_handedness:
        p = -p
    ok = _ascent(V)       # the format needs V > 0: from just after release to apogee
    ft, V, qbar, p, h, mach = ft[ok], V[ok], qbar[ok], p[ok], h[ok], (V / sound)[ok]
    in_span = (t >= ft[0]) & (t <= ft[-1])
    notes = [
        "ADIS t_s and ARTS2 MET share their zero: ARTS2 acceleration matches the ADIS axial "
        "specific force minus 1 g best with no offset (within 0.02 s)",
        f"altitude: ARTS2 integrated altitude x {scale:.4f} (baro at apogee) + {PSAS_SITE_ASL:.0f} m site",
        "p: ADIS roll gyro, zero-phase 20 Hz low-pass, on a 100 Hz /flight grid",
        f"IMU: {int(in_span.sum())} samples, median interval {np.median(np.diff(t)) * 1e3:.3f} ms, "
        f"{int(np.sum(np.diff(t) > 0.005))} gaps over 5 ms (kept as gaps)",
    ]
    return Flight("psas", "PSAS Launch 12 (LV2.3, 2015-07-19)", t[in_span], imu[in_span], ft,
                  np.column_stack([V, qbar, p]), h, mach, dict(PSAS_VEHICLE),
                  "x = ADIS x (roll, forward); y, z = ADIS y, z (sensor triad, right-handed)"
                  + ("; MIRRORED (p -> -p) for the handedness test" if flip_handedness else ""),
                  notes)


# --- Illinois IREC 2023 -----------------------------------------------------------------

IREC_VEHICLE = {
    # ASSUMED (Intrepid III coast): a 6 in (0.157 m) airframe, 30 kg after burnout, about
    # 3.5 m long (I = m L^2 / 12), Ix of a thin tube.  Nothing here is from the team.
    "mass": 30.0, "inertia_lateral": 30.0, "inertia_roll": 0.17,
    "diameter": 0.157, "ref_area": math.pi * 0.157 ** 2 / 4,
}


def _read_easymega(path) -> dict:
    rows = [r for r in csv.reader(open(path, newline="")) if len(r) == 30]   # the last row is cut
    head = [h.strip().lstrip("#") for h in rows[0]]
    out = {}
    for i, name in enumerate(head):
        col = [r[i].strip() for r in rows[1:]]
        try:
            out[name] = np.array([float(x) for x in col])
        except ValueError:
            out[name] = np.array(col)
    return out


def load_irec(mirror: bool = True) -> Flight:
    """Illinois IREC 2023 (Intrepid III): EasyMega at 100 Hz.

    Axes: x along the body (``accel_x``, +9.8 on the pad; ``gyro_roll``).
    Pitch rate pairs with ``accel_z`` and yaw rate with ``accel_y`` (the
    moment equations: ``q' - p r`` follows ``az``, ``r' + p q`` follows
    ``-ay``).  The export's (roll, pitch, yaw) with (accel_x, accel_y, accel_z)
    is a left-handed set for the equations of motion: with the logged roll
    sense, the coupling terms have the wrong sign (the fit and the moment
    correlations both say so).  ``mirror=True`` (default) flips the y axis:
    ``q = gyro_pitch``, ``r = -gyro_yaw``, ``ay = -accel_y``, ``az = accel_z``,
    ``p = gyro_roll``.  ``mirror=False`` writes the export's axes as they are.
    """
    d = _read_easymega(REAL_DIR / IREC_LOG)
    t = d["time"]
    keep = np.concatenate([[True], np.diff(t) > 0])          # exact duplicate rows (every ~0.3 s)
    d = {k: v[keep] for k, v in d.items()}
    t = d["time"]
    sy = -1.0 if mirror else 1.0
    imu = np.column_stack([d["gyro_pitch"] * DEG, sy * d["gyro_yaw"] * DEG,
                           sy * d["accel_y"], d["accel_z"]])
    p_all = d["gyro_roll"] * DEG
    # speed: the EasyMega's integrated speed (m/s).  Height: the baro misreads from Mach ~0.9
    # through the supersonic coast (1.3 km low at 7 s, still 1 km low at 14 s); the integral of
    # the speed is smooth but reads 6 % high at apogee (tilt, accelerometer scale): altitude is
    # that integral scaled to the baro at apogee, plus the pad's baro altitude (ASL).
    pad_asl = float(np.median(d["altitude"][(t > -1) & (t < -0.05)]))
    go = t >= 0
    tt, V_all = t[go], d["speed"][go]
    path_len = np.concatenate([[0.0], cumulative_trapezoid(V_all, tt)])
    i_apo = int(np.argmax(np.where(tt > 25.0, d["height"][go], -np.inf)))   # subsonic: baro good
    near = slice(max(i_apo - 50, 0), i_apo + 50)
    scale = float(np.mean(d["height"][go][near]) / np.mean(path_len[near]))
    h = pad_asl + scale * path_len
    T, _, rho, sound = isa(h)
    V = V_all
    qbar = 0.5 * rho * V ** 2
    p = p_all[go]
    sel = _ascent(V)
    ft = tt[sel]
    in_span = (t >= ft[0]) & (t <= ft[-1])
    notes = [
        f"dropped {int((~keep).sum())} exact duplicate rows (repeated time stamps) and the cut last row",
        f"altitude: integral of the speed x {scale:.4f} (baro at apogee) + pad {pad_asl:.0f} m ASL (baro)",
        "p: gyro_roll as logged (no filtering), one /flight message per IMU sample",
        "time stamps are rounded to 10 ms in the export",
    ]
    return Flight("irec", "Illinois IREC 2023 (Intrepid III, EasyMega)", t[in_span], imu[in_span], ft,
                  np.column_stack([V[sel], qbar[sel], p[sel]]), h[sel], (V / sound)[sel],
                  dict(IREC_VEHICLE),
                  ("x = along (accel_x, gyro_roll); y = -accel_y axis, z = accel_z axis: "
                   "q = gyro_pitch, r = -gyro_yaw, ay = -accel_y, az = accel_z, p = gyro_roll")
                  if mirror else
                  "x = along; y = accel_y, z = accel_z axes as exported: q = gyro_pitch, "
                  "r = gyro_yaw, p = gyro_roll (left-handed for the equations)",
                  notes)


def dimensional(vehicle: dict, cond: dict, Cza: float, Cma: float, Cmq: float) -> dict:
    """Dimensional derivatives, independent of the assumed vehicle constants.

    ``Z_alpha = qbar S Cza / m`` (m/s^2 per rad), ``M_alpha = qbar S d Cma / I``
    (1/s^2), ``M_q = qbar S d^2 Cmq / (2 V I)`` (1/s).
    """
    m, I, d, S = (vehicle[k] for k in ("mass", "inertia_lateral", "diameter", "ref_area"))
    q, V = cond["qbar"], cond["V"]
    return {"Z_alpha": q * S * Cza / m, "M_alpha": q * S * d * Cma / I,
            "M_q": q * S * d * d * Cmq / (2 * V * I)}
