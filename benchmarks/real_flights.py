"""Benchmark 6: spinfit on two real rocket flights.

PSAS Launch 12 (ADIS16405 at ~819 Hz, ARTS2 speed and altitude) and the
Illinois IREC 2023 EasyMega log (100 Hz, strong spin).  The CSV logs are read
from ``/work/shared/real/`` (or ``$SPINFIT_REAL_DIR``); without them the
script prints one line and exits 0.  They have no licence: each flight is
imported with ``spinfit import csv``'s presets (``_real_logs.py``) into an MCAP recording with the project's own
``RecordingWriter`` in a temporary folder, never inside the repository, and
read back with ``read_recording`` like any other file.

Per coast window: the base fit, from spinfit's own start and from starts at
the measured weathercock frequency (``Cza, Cma, Cmq`` with Cramer-Rao and
coloured sigmas, the dimensional ``M_alpha``); a reference fit with the
offsets (``trim, gyro_bias, accel_bias``), for PSAS also on the window
low-passed at 10 Hz; the residual analysis (noise floors, the model's
body-axis modes against the spectral peaks of the measured rates) and
``diagnose --auto`` (which effects it adds, what the residual does, the
summary), stopped before a nonlinear effect or at a time budget.  Then the
physics checks: the stiffness ``M_alpha / qbar`` and the weathercock
frequency against dynamic pressure, the axis handedness (the mirror image
fitted too), the IREC offsets against the spin rate; the same recording
from a foreign MCAP writer; and the ``spinfit`` CLI on the converted files.
Its figures are in ``benchmarks/README.md``, section 12; ``docs/real-flights.md`` is the
user's guide to the same logs.

Run: ``python benchmarks/real_flights.py [--flight psas|irec|all] [--quick]
[--max-steps 4] [--budget 90] [--uncapped] [--workers 2] [--no-cli]
[--keep DIR] [--json OUT.json]`` (about 4 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).parent))

import _real_logs as logs  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

# Coast windows: after burnout, before apogee; short, so that the conditions vary little.
# (start, end, run auto): auto costs 15-50 s per step on the 819 Hz windows; the last window
# of each flight (low dynamic pressure) gets the fits only, to keep the run near 6 minutes.
WINDOWS = {
    "psas": [(5.7, 6.2, True), (7.5, 8.5, True), (9.0, 10.0, True), (11.0, 12.0, True),
             (13.0, 14.0, True), (15.0, 16.0, True), (18.0, 19.0, True), (21.0, 22.5, False)],
    "irec": [(7.0, 8.0, True), (9.0, 10.5, True), (15.5, 17.0, True), (18.0, 20.0, True),
             (21.0, 23.0, True), (24.0, 26.0, True), (28.0, 30.0, True), (32.0, 34.0, False)],
}
QUICK = {"psas": [(9.0, 10.0, True), (15.0, 16.0, True)], "irec": [(18.0, 20.0, True), (24.0, 26.0, True)]}
# windows for the handedness test (the model with offsets: trim, accel_bias)
HANDEDNESS = {"psas": [(9.0, 10.0), (11.0, 12.0), (15.0, 16.0)],
              "irec": [(18.0, 20.0), (21.0, 23.0), (24.0, 26.0)]}
HANDEDNESS_MODEL = "trim,accel_bias"
# the reference model: the base model with the constant offsets a real flight always has
REFERENCE_MODEL = "trim,gyro_bias,accel_bias"
CHANNELS = ("q", "r", "ay", "az")


# ----------------------------------------------------------------------------- analysis helpers


def spectral_peaks(t, q, r, fmax=15.0, n=2):
    """The strongest peaks of ``q + i r`` (signed Hz: + turns from y towards z), strongest first."""
    from scipy.signal import detrend, find_peaks
    dt = float(np.median(np.diff(t)))
    tu = np.arange(t[0], t[-1], dt)
    z = detrend(np.interp(tu, t, q)) + 1j * detrend(np.interp(tu, t, r))
    nfft = 1 << 16
    Z = np.abs(np.fft.fftshift(np.fft.fft(z * np.hanning(z.size), nfft)))
    f = np.fft.fftshift(np.fft.fftfreq(nfft, dt))
    idx, _ = find_peaks(Z)
    idx = idx[(np.abs(f[idx]) > 0.25) & (np.abs(f[idx]) < fmax)]
    idx = idx[np.argsort(-Z[idx])]
    res = 1.0 / (t[-1] - t[0])
    out = []
    for i in idx:
        if all(abs(f[i] - g) > res for g, _ in out):
            out.append((float(f[i]), float(Z[i])))
        if len(out) == n:
            break
    top = out[0][1] if out else 1.0
    return [(fr, a / top) for fr, a in out]


def effective_fraction(e):
    """``N_eff / N`` of a residual series (sum of its autocorrelation until it drops below 0.05)."""
    e = e - e.mean()
    var = e @ e
    if var == 0:
        return 1.0
    s = 1.0
    for k in range(1, e.size // 4):
        rk = (e[:-k] @ e[k:]) / var
        if rk < 0.05:
            break
        s += 2 * rk
    return 1.0 / s


def log_likelihood(result) -> float:
    """Concentrated Gaussian log-likelihood of a fit: per-channel variances at their ML values.

    ``-N/2 sum_c log R_c - (N C / 2)(1 + log 2 pi)``, from the fit's residual RMS.
    """
    n = result.samples
    R = np.array([max(ch.rms, 1e-300) ** 2 for ch in result.channels.values()])
    return float(-0.5 * n * np.sum(np.log(R)) - 0.5 * n * R.size * (1.0 + np.log(2.0 * np.pi)))


def collapsed(values) -> bool:
    """The degenerate solution: no aerodynamic stiffness, the offsets carried by huge v0, w0."""
    return abs(values["Cma"]) < 0.5 and abs(values["Cza"]) < 0.5


def fit_starts(s, data, vehicle, f_nonrolling):
    """Starting points: spinfit's own (data guesses), then the measured frequency.

    The frequency start puts ``Cma`` where the strongest weathercock peak says
    (``M_alpha = -(2 pi f)^2``), ``Cza`` at -5 and -20, ``Cmq`` at -100 and the
    lateral velocities at zero, given (so spinfit's guesses do not replace them).
    """
    out = [("spinfit", s.params)]
    qSd = float(np.mean(data.qbar)) * vehicle["ref_area"] * vehicle["diameter"]
    lo, hi = s.params["Cma"].declaration.bounds
    for f in f_nonrolling:
        cma = float(np.clip(-(2 * np.pi * f) ** 2 * vehicle["inertia_lateral"] / qSd, lo * 0.99, -0.5))
        n = max(3, min(data.n // 20, 25))
        q0, r0 = (float(np.mean(data.y[:n, i])) for i in (0, 1))
        for cza in (-5.0, -20.0):
            values = {"Cma": cma, "Cza": cza, "Cmq": -100.0, "v0": 0.0, "w0": 0.0, "q0": q0, "r0": r0}
            values = {k: v for k, v in values.items() if k in s.params.free_names}
            ps = s.params
            for k, v in values.items():
                ps = ps.given_value(k, v)
            out.append((f"f={f:.2f}Hz,Cza={cza:g}", ps))
    return out


def coeffs(result, vehicle, cond):
    out = {}
    for n in ("Cza", "Cma", "Cmq"):
        out[n] = {"value": result.value(n), "sigma": result.sigma(n),
                  "sigma_coloured": result.sigma_coloured(n)}
    vals = {n: out[n]["value"] for n in out}
    dim = logs.dimensional(vehicle, cond, vals["Cza"], vals["Cma"], vals["Cmq"])
    out["dimensional"] = dim
    out["f_alpha_hz"] = (float(np.sqrt(-dim["M_alpha"]) / (2 * np.pi)) if dim["M_alpha"] < 0 else None)
    out["collapsed"] = collapsed(vals)
    return out


# ----------------------------------------------------------------------------- one window

_RECORDINGS: dict = {}


def _recording(path):
    from replay.recording import read_recording
    if path not in _RECORDINGS:
        _RECORDINGS[path] = read_recording(path)
    return _RECORDINGS[path]


class _Stop(Exception):
    pass


def run_window(job: dict) -> dict:
    """Base fit, reference fits and auto on one window (runs in a worker process).

    Runtime warnings (numpy, scipy) are recorded with the phase they came from.
    """
    import warnings
    phase = {"now": "conversion"}
    seen: list = []
    orig = warnings.showwarning

    def record(message, category, filename, lineno, file=None, line=None):
        seen.append(f"{phase['now']}: {category.__name__}: {message} ({Path(filename).name}:{lineno})")

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = record
        try:
            out = _run_window(job, phase)
        finally:
            warnings.showwarning = orig
    counts: dict = {}
    for w in seen:
        counts[w] = counts.get(w, 0) + 1
    out["runtime_warnings"] = counts
    return out


def reference_fit(data, vehicle, f_nr, effects=REFERENCE_MODEL):
    """The best of the starts for a model with offsets; returns the result and its log-likelihood."""
    from estimator.fitting.output_error import fit
    from service.options import setup
    s = setup(effects, None, None, None, {})
    fits = [fit(s.model, data, ps) for _, ps in fit_starts(s, data, vehicle, f_nr)]
    lls = [log_likelihood(r) for r in fits]
    i = int(np.argmax(lls))
    return fits[i], lls[i]


def lowpassed(rec, window, cutoff=10.0, every=8):
    """The window low-passed (zero phase, 4th order) and decimated: the vibration band removed."""
    from scipy.signal import butter, sosfiltfilt

    from estimator.data import FlightData
    a, b = window
    pad = 0.3
    d = rec.flight_data(None, max(a - pad, float(rec.imu_t[0])), b + pad)
    fs = 1.0 / float(np.median(np.diff(d.t)))
    y = sosfiltfilt(butter(4, cutoff / (0.5 * fs), output="sos"), d.y, axis=0)
    idx = np.where((d.t >= a) & (d.t <= b))[0][::every]
    return FlightData(d.t[idx], y[idx], d.V[idx], d.qbar[idx], d.p[idx], d.vehicle)


def _summary(result, ll, vehicle, cond):
    c = coeffs(result, vehicle, cond)
    c.update({"ll": ll, "converged": result.converged,
              "fit_percent": {k: v.fit_percent for k, v in result.channels.items()},
              "at_bound": [w for w in result.warnings if w.startswith("at a bound")]})
    return c


def _run_window(job: dict, phase: dict) -> dict:
    from estimator.diagnosis.loop import auto
    from estimator.fitting.output_error import fit
    from estimator.model import effects as catalog
    from estimator.model.model import Model
    from service.options import setup

    t_start = time.perf_counter()
    a, b = job["window"]
    out = {"flight": job["flight"], "window": [a, b], "cond": job["cond"]}
    rec = _recording(job["path"])
    vehicle = job["vehicle"]
    try:
        data = rec.flight_data(None, a, b)
    except Exception as exc:  # report, do not hide
        out["error"] = f"flight_data: {type(exc).__name__}: {exc}"
        return out
    out["samples"] = int(data.n)
    out["peaks"] = spectral_peaks(data.t, data.y[:, 0], data.y[:, 1])
    p_hz = float(np.mean(data.p)) / (2 * np.pi)
    out["p_hz"] = p_hz
    # body-axis peak -> non-rolling frequency (right-handed axes: f_nonrolling = f_body + p)
    out["f_nonrolling_hz"] = [abs(f + p_hz) for f, _ in out["peaks"]]
    s = setup(job.get("effects", ""), None, None, None, rec.instruments())

    # 1. the base fit: spinfit's own start, and starts placed at the measured frequency
    phase["now"] = "base fit"
    t0 = time.perf_counter()
    try:
        starts = fit_starts(s, data, vehicle, out["f_nonrolling_hz"][:1])
        tried = []
        for label, params in starts:
            r = fit(s.model, data, params)
            tried.append((label, params, r))
    except Exception as exc:
        out["error"] = f"base fit: {type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc()
        return out
    lls = [log_likelihood(r) for *_, r in tried]
    best = int(np.argmax(lls))
    label, params, base = tried[best]
    default = tried[0][2]
    out["starts"] = [{"start": lab, "ll": ll, "Cma": r.value("Cma"), "Cza": r.value("Cza"),
                      "converged": r.converged, "collapsed": collapsed({"Cma": r.value("Cma"), "Cza": r.value("Cza")})}
                     for (lab, *_, r), ll in zip(tried, lls)]
    out["best_start"] = label
    out["base_seconds"] = time.perf_counter() - t0
    out["default"] = coeffs(default, vehicle, job["cond"])
    out["default"].update({"converged": default.converged, "ll": lls[0]})
    out["base"] = coeffs(base, vehicle, job["cond"])
    out["base"].update({
        "converged": base.converged, "warnings": list(base.warnings), "message": base.message,
        "ll": lls[best],
        "rms": {c: base.channels[c].rms for c in CHANNELS},
        "fit_percent": {c: base.channels[c].fit_percent for c in CHANNELS},
        "neff_fraction": {c: effective_fraction(base.residuals[:, i]) for i, c in enumerate(CHANNELS)},
        "v0w0": [base.value("v0"), base.value("w0")]})

    # reference fits: the model with offsets (raw), and for the 819 Hz log the same on the
    # 10 Hz low-passed, decimated window (is the rigid-body part consistent without the vibration?)
    phase["now"] = "reference fit"
    try:
        ref, ll = reference_fit(data, vehicle, out["f_nonrolling_hz"][:1])
        out["reference"] = _summary(ref, ll, vehicle, job["cond"])
        if job["lowpass"]:
            phase["now"] = "reference fit, low-passed"
            lp = lowpassed(rec, (a, b))
            ref, ll = reference_fit(lp, vehicle, out["f_nonrolling_hz"][:1])
            out["reference_lowpass"] = _summary(ref, ll, vehicle, job["cond"])
            out["reference_lowpass"]["samples"] = int(lp.n)
    except Exception as exc:  # report, do not hide
        out["reference_error"] = f"{phase['now']}: {type(exc).__name__}: {exc}"
        out["reference_traceback"] = traceback.format_exc()

    if not job["auto"]:
        from estimator.diagnosis.residuals import analyse
        from estimator.fitting.noise import noise_floor
        an = analyse(s.model, base.parameters, data, base.prediction, floor=noise_floor(data.y))
        out["floor"] = {c: an.channels[c].noise_floor for c in CHANNELS}
        out["base_modes"] = [{"name": m.name, "hz": m.hz, "damping": m.damping} for m in an.modes]
        out["seconds"] = time.perf_counter() - t_start
        return out

    # 2. auto (its first step diagnoses the base fit: floors, modes, candidates)
    phase["now"] = "auto"
    order = {n: i for i, n in enumerate(catalog.names())}
    steps: list = []
    stop = {"reason": None}
    t_auto = time.perf_counter()

    def on_step(step):
        steps.append(step)
        d = step.diagnosis
        if d.adequate or d.best is None or len(steps) > job["max_steps"]:
            return
        group = [d.best] + [c for c in d.candidates if c.effect in d.best.equivalent_to
                            and c.result is not None]
        chosen = min(group, key=lambda c: (c.dof, order[c.effect]))
        if not job["uncapped"]:
            nxt = Model(step.effects).with_effect(chosen.effect)
            if not nxt.linear:
                stop["reason"] = (f"stopped before adding {chosen.effect} (dBIC {chosen.delta_bic:.0f}): "
                                  "a nonlinear model makes every later step take minutes")
                raise _Stop
            if time.perf_counter() - t_auto > job["budget"]:
                stop["reason"] = (f"stopped at the time budget ({job['budget']:.0f} s) before adding "
                                  f"{chosen.effect} (dBIC {chosen.delta_bic:.0f})")
                raise _Stop

    try:
        auto(s.model, data, params, max_steps=job["max_steps"], on_step=on_step)
    except _Stop:
        pass
    except Exception as exc:
        out["auto_error"] = f"{type(exc).__name__}: {exc}"
        out["auto_traceback"] = traceback.format_exc()
    out["auto_seconds"] = time.perf_counter() - t_auto
    if steps:
        d0 = steps[0].diagnosis
        out["floor"] = {c: d0.analysis.channels[c].noise_floor for c in CHANNELS}
        out["base_modes"] = [{"name": m.name, "hz": m.hz, "damping": m.damping} for m in d0.analysis.modes]
        out["base_candidates"] = [{"effect": c.effect, "delta_bic": c.delta_bic, "significant": c.significant,
                                   "equivalent_to": list(c.equivalent_to), "error": c.error}
                                  for c in d0.candidates[:5]]
        last = steps[-1]
        dl = last.diagnosis
        fin = dl.result
        if stop["reason"] is None:
            if dl.adequate:
                stop["reason"] = "adequate"
            elif dl.best is None:
                stop["reason"] = "no significant candidate"
            elif len(steps) > job["max_steps"]:
                stop["reason"] = f"max steps ({job['max_steps']})"
            elif "auto_error" in out:
                stop["reason"] = "error"
        out["auto"] = {
            "effects": list(fin.model.effects),
            "steps": [{"added": st.added, "equivalent_to": list(st.equivalent_to),
                       "rms": st.rms, "excess": {c: st.rms[c] / out["floor"][c] for c in CHANNELS}}
                      for st in steps],
            "adequate": dl.adequate, "stop": stop["reason"], "summary": dl.summary,
            "modes": [{"name": m.name, "hz": m.hz, "damping": m.damping} for m in dl.analysis.modes],
            "final": coeffs(fin, vehicle, job["cond"]),
            "converged": fin.converged, "warnings": list(fin.warnings),
            "unidentified": list(dl.unidentified),
            "params": {n: [fin.value(n), fin.sigma(n)] for n in fin.free_names
                       if n not in ("v0", "w0", "q0", "r0", "Cza", "Cma", "Cmq")},
            "next": None if dl.best is None else dl.best.effect,
        }
    out["seconds"] = time.perf_counter() - t_start
    return out


def run_handedness(job: dict) -> dict:
    """The same window fitted with the chosen axes and with their mirror image."""
    from estimator.fitting.output_error import fit
    from service.options import setup
    out = {"flight": job["flight"], "window": job["window"], "fits": {}}
    for key, path in (("chosen", job["path"]), ("mirror", job["mirror_path"])):
        rec = _recording(path)
        s = setup(HANDEDNESS_MODEL, None, None, None, rec.instruments())
        data = rec.flight_data(None, *job["window"])
        try:
            peaks = spectral_peaks(data.t, data.y[:, 0], data.y[:, 1])
            p_hz = float(np.mean(data.p)) / (2 * np.pi)
            fits = [fit(s.model, data, ps)
                    for _, ps in fit_starts(s, data, job["vehicle"], [abs(f + p_hz) for f, _ in peaks[:1]])]
            r = max(fits, key=log_likelihood)
            out["fits"][key] = {"ll": log_likelihood(r), "Cma": r.value("Cma"), "Cza": r.value("Cza"),
                                "converged": r.converged,
                                "collapsed": collapsed({"Cma": r.value("Cma"), "Cza": r.value("Cza")})}
        except Exception as exc:
            out["fits"][key] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


# ----------------------------------------------------------------------------- another writer


def foreign_writer_check(flight: logs.Flight, tmp: Path, own_path: Path) -> dict:
    """The same flight written by the plain ``mcap`` library, not by spinfit's writer.

    Written the way another tool might: no compression, a different chunk size, its own
    schema texts, extra fields, keys in another order, integer-looking metadata, and all
    ``/flight`` messages before all ``/imu`` messages (so ``log_time`` is not in order
    across topics).  ``read_recording`` must return the same arrays as from spinfit's file.
    """
    from mcap.writer import CompressionType, Writer

    from replay.recording import read_recording
    path = tmp / f"{flight.name}_foreign.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=1 << 20, compression=CompressionType.NONE)
        w.start(profile="", library="another-writer 0.1")
        w.add_metadata("vehicle", {k: (f"{v:g}" if k != "mass" else str(int(round(v))))
                                   for k, v in flight.vehicle.items()})
        sch_i = w.register_schema("ext.ImuSample", "jsonschema",
                                  json.dumps({"type": "object", "title": "imu from a CSV"}).encode())
        sch_f = w.register_schema("ext.FlightConditions", "jsonschema", b'{"type": "object"}')
        ch_f = w.register_channel("/flight", "json", sch_f)
        ch_i = w.register_channel("/imu", "json", sch_i)
        for t, (V, qbar, p) in zip(flight.flight_t, flight.flight):
            ns = round(float(t) * 1e9)
            w.add_message(ch_f, log_time=ns, publish_time=ns, data=json.dumps(
                {"p": float(p), "qbar": float(qbar), "V": float(V), "t": float(t), "source": "ARTS2/ISA"}).encode())
        for t, (q, r, ay, az) in zip(flight.imu_t, flight.imu):
            ns = round(float(t) * 1e9)
            w.add_message(ch_i, log_time=ns, publish_time=ns, data=json.dumps(
                {"az": float(az), "ay": float(ay), "r": float(r), "q": float(q), "t": float(t),
                 "seq": int(ns // 1000)}).encode())
        w.finish()
    a, b = read_recording(path), read_recording(own_path)
    out = {"flight": flight.name, "bytes": path.stat().st_size, "report": a.report.lines(),
           "good": dict(a.report.good), "bad": dict(a.report.bad)}
    same = (a.imu_t.shape == b.imu_t.shape and a.flight_t.shape == b.flight_t.shape)
    out["same_shape"] = bool(same)
    if same:
        out["max_diff"] = float(max(np.max(np.abs(a.imu - b.imu)), np.max(np.abs(a.flight - b.flight)),
                                    np.max(np.abs(a.imu_t - b.imu_t)), np.max(np.abs(a.flight_t - b.flight_t))))
    out["vehicle_equal"] = a.vehicle().as_dict() == _approximately(b.vehicle().as_dict())
    return out


def _approximately(d):
    """Equality up to the rounding of the foreign writer's '%g' metadata."""
    class _A(dict):
        def __eq__(self, other):
            return all(np.isclose(other[k], v, rtol=1e-5) for k, v in self.items())
    return _A(d)


# ----------------------------------------------------------------------------- CLI cross-check


def cli_check(flight, path, window, api_result, with_auto):
    """``spinfit fit`` (and ``diagnose --auto``) on the converted file, against the API's numbers."""
    exe = Path(sys.executable).with_name("spinfit")
    cmd = [str(exe) if exe.exists() else "spinfit", "fit", str(path), "--start", str(window[0]),
           "--end", str(window[1]), "--json"]
    out = {"flight": flight, "window": window}
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    out["fit_seconds"] = time.perf_counter() - t0
    out["fit_rc"] = p.returncode
    out["fit_stderr"] = p.stderr.strip()[-400:]
    try:
        doc = json.loads(p.stdout)
        out["fit_Cma"] = doc["parameters"]["Cma"]["value"]
        out["fit_converged"] = doc["converged"]
        out["fit_read_report"] = {k: doc["recording"][k] for k in ("good", "bad", "complete", "damage")}
        if api_result and "default" in api_result:
            out["fit_matches_api"] = bool(np.isclose(out["fit_Cma"], api_result["default"]["Cma"]["value"],
                                                     rtol=1e-9, atol=1e-12))
    except (ValueError, KeyError) as exc:
        out["fit_parse_error"] = f"{type(exc).__name__}: {exc}; stdout {p.stdout[:200]!r}"
    if with_auto:
        cmd = cmd[:1] + ["diagnose"] + cmd[2:] + ["--auto", "--max-steps", "1"]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        out["diag_seconds"] = time.perf_counter() - t0
        out["diag_rc"] = p.returncode
        try:
            doc = json.loads(p.stdout)
            out["diag_effects"] = doc["effects"]
            out["diag_adequate"] = doc["adequate"]
        except (ValueError, KeyError) as exc:
            out["diag_parse_error"] = f"{type(exc).__name__}: {exc}; stderr {p.stderr[-300:]!r}"
    return out


# ----------------------------------------------------------------------------- report


def _pm(v, s, sc=None, fmt="{:.3g}"):
    if v is None:
        return "-"
    txt = fmt.format(v)
    if s is not None and np.isfinite(s):
        txt += "±" + fmt.format(s)
    if sc is not None and np.isfinite(sc):
        txt += f" ({fmt.format(sc)})"
    return txt


def _short(effects):
    abbrev = {"accel_bias": "a_bias", "gyro_bias": "g_bias", "accel_lever_arm": "a_lever",
              "accel_scale": "a_scale", "gyro_scale": "g_scale", "gyro_dynamics": "g_dyn",
              "accel_dynamics": "a_dyn", "gyro_delay": "g_delay", "accel_delay": "a_delay",
              "gyro_misalignment": "g_misal", "accel_misalignment": "a_misal",
              "cubic_stiffness": "cubic", "magnus": "magnus", "trim": "trim"}
    return ",".join(abbrev.get(e, e) for e in effects) or "-"


def report(flight: logs.Flight, results: list, hand: list, pad_noise: dict, offsets: dict | None = None):
    print()
    print("=" * 110)
    print(f"{flight.title}")
    print(f"axes: {flight.axes}")
    veh = flight.vehicle
    print("vehicle (ASSUMED): " + ", ".join(f"{k} {v:.4g}" for k, v in veh.items()))
    for n in flight.notes:
        print(f"  - {n}")
    print("on the pad, before launch: std / white-noise floor (4th differences): "
          + ", ".join(f"{c} {v[0]:.3g} / {v[1]:.3g}" for c, v in pad_noise.items()))

    print("\nwindows: conditions, and the two strongest body-axis peaks of q + i r (signed Hz, relative size)")
    print(f"{'span (s)':<12}{'N':>6}{'V m/s':>8}{'Mach':>6}{'qbar kPa':>10}{'dq/q':>6}{'p rad/s':>9}"
          f"{'peaks q+ir':>25}{'centre':>8}{'-p/2pi':>8}{'f_nr Hz':>9}")
    for r in results:
        c = r["cond"]
        pk = " ".join(f"{f:+.2f}({a:.2f})" for f, a in r.get("peaks", []))
        fnr = f"{r['f_nonrolling_hz'][0]:.2f}" if r.get("f_nonrolling_hz") else "-"
        centre = (f"{np.mean([f for f, _ in r['peaks']]):.2f}"
                  if len(r.get("peaks", [])) == 2 and r["peaks"][1][1] > 0.3 else "-")
        print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}{r.get('samples', 0):>6}{c['V']:8.0f}{c['mach']:6.2f}"
              f"{c['qbar'] / 1e3:10.2f}{c['qbar_change']:6.2f}{c['p']:9.2f} {pk:>24}{centre:>8}"
              f"{-r.get('p_hz', 0.0):8.2f}{fnr:>9}")
    print("  (right-handed axes: a spinning vehicle's two body-axis peaks sit at -p/2pi +- f_nr; "
          "f_nr = |strongest peak + p/2pi|)")

    print("\nbase fit: spinfit's own start against starts at the measured frequency (best log-likelihood kept)")
    print(f"{'span (s)':<12}{'spinfit start: Cma':>20}{'logL':>10}{'':>20}{'best start':>22}{'logL':>10}"
          f"{'Cma':>10}{'dlogL':>9}")
    for r in results:
        if "starts" not in r:
            continue
        d = r["starts"][0]
        bst = max(r["starts"], key=lambda x: x["ll"])
        fl = ("COLLAPSED " if d["collapsed"] else "") + ("" if d["converged"] else "NOT conv.")
        print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}{d['Cma']:20.4g}{d['ll']:10.1f}{fl:>20}"
              f"{bst['start']:>22}{bst['ll']:10.1f}{bst['Cma']:10.4g}{bst['ll'] - d['ll']:9.1f}")

    print("\nbase fit (best start; Cza, Cma, Cmq: value ± Cramer-Rao sigma (coloured sigma)); M_alpha = qbar S d Cma / I")
    print(f"{'span (s)':<12}{'Cza':>24}{'Cma':>24}{'Cmq':>28}{'M_alpha 1/s2':>13}{'f_alpha':>8}{'f_nr':>6}"
          f"{'modes Hz':>12}  flags")
    for r in results:
        if "base" not in r:
            print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f} ERROR {r.get('error')}")
            continue
        b = r["base"]
        modes = "/".join(f"{m['hz']:.2f}" for m in r.get("base_modes", []))
        flags = []
        if not b["converged"]:
            flags.append("NOT converged")
        if b["collapsed"]:
            flags.append("COLLAPSED (Cma,Cza ~ 0)")
        fnr = r["f_nonrolling_hz"][0] if r.get("f_nonrolling_hz") else None
        if fnr and (not b["f_alpha_hz"] or abs(b["f_alpha_hz"] / fnr - 1) > 0.3):
            flags.append("f_alpha far from f_nr")
        flags += [w for w in b["warnings"] if w.startswith("at a bound")]
        fa = f"{b['f_alpha_hz']:.2f}" if b["f_alpha_hz"] else "-"
        print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}"
              f"{_pm(b['Cza']['value'], b['Cza']['sigma'], b['Cza']['sigma_coloured']):>24}"
              f"{_pm(b['Cma']['value'], b['Cma']['sigma'], b['Cma']['sigma_coloured']):>24}"
              f"{_pm(b['Cmq']['value'], b['Cmq']['sigma'], b['Cmq']['sigma_coloured']):>28}"
              f"{b['dimensional']['M_alpha']:13.4g}{fa:>8}{(fnr or float('nan')):6.2f}{modes:>12}  {'; '.join(flags)}")

    print("\nbase fit residuals: rms / noise floor (4th differences), fit %, and N_eff/N of the residual")
    print(f"{'span (s)':<12}" + "".join(f"{c + ' rms':>10}{'floor':>9}{'x':>6}{'fit%':>6}{'Neff':>6}" for c in CHANNELS))
    for r in results:
        if "base" not in r or "floor" not in r:
            continue
        b = r["base"]
        line = f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}"
        for c in CHANNELS:
            line += (f"{b['rms'][c]:10.3g}{r['floor'][c]:9.3g}{b['rms'][c] / r['floor'][c]:6.1f}"
                     f"{b['fit_percent'][c]:6.0f}{b['neff_fraction'][c]:6.3f}")
        print(line)

    print("\ndiagnose --auto: effects added (equivalent alternatives), rms x floor at the end, final coefficients")
    print(f"{'span (s)':<12}{'added':<44}{'x floor q/r/ay/az':>20}{'Cma final':>22}{'M_alpha':>10}"
          f"{'f_alpha':>8}{'modes Hz':>12}{'time s':>8}  stop")
    for r in results:
        if "auto" not in r:
            if "auto_error" in r:
                print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f} auto ERROR {r.get('auto_error')}")
            elif "base" in r:
                print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}(base fit only)")
            continue
        a = r["auto"]
        added = " ".join(("+" + _short([s["added"]]) + (f"(~{_short(s['equivalent_to'])})" if s["equivalent_to"] else ""))
                         for s in a["steps"][1:]) or "(none)"
        ex = "/".join(f"{v:.1f}" for v in a["steps"][-1]["excess"].values())
        f = a["final"]
        fa = f"{f['f_alpha_hz']:.2f}" if f["f_alpha_hz"] else "-"
        modes = "/".join(f"{m['hz']:.2f}" for m in a["modes"])
        flag = " COLLAPSED" if f["collapsed"] else ""
        print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}{added:<44}{ex:>20}"
              f"{_pm(f['Cma']['value'], f['Cma']['sigma']):>22}{f['dimensional']['M_alpha']:10.4g}{fa:>8}"
              f"{modes:>12}{r['auto_seconds']:8.1f}  {a['stop']}{flag}")
    print("\ndiagnose --auto: final parameters of the added effects, and the summary")
    for r in results:
        if "auto" not in r:
            continue
        a = r["auto"]
        pars = ", ".join(f"{k}={v:.4g}" + (f"±{s:.2g}" if s is not None else "") for k, (v, s) in a["params"].items())
        print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f} [{', '.join(a['effects']) or 'base'}] {pars}")
        fin = a["final"]
        print(f"{'':12}Cza {_pm(fin['Cza']['value'], fin['Cza']['sigma'])}, Cmq {_pm(fin['Cmq']['value'], fin['Cmq']['sigma'])}"
              + (f"; not identified: {', '.join(a['unidentified'])}" if a["unidentified"] else "")
              + ("" if a["converged"] else "; final fit NOT converged"))
        print(f"{'':12}{a['summary']}")
    for r in results:
        for key in ("error", "auto_error", "reference_error"):
            if key in r:
                print(f"\nERROR ({key}) in window {r['window']}: {r[key]}")
                print(r.get(key.replace("error", "traceback"), ""))

    print(f"\nreference fit: {REFERENCE_MODEL} (the offsets a real log always has), best of the same starts"
          + ("; and on the window low-passed at 10 Hz (zero phase) and decimated 8x" if any(
              "reference_lowpass" in r for r in results) else ""))
    lp = any("reference_lowpass" in r for r in results)
    print(f"{'span (s)':<12}{'Cza':>9}{'Cma':>9}{'Cmq':>9}{'M_alpha':>10}{'f_alpha':>8}{'f_nr':>6}"
          f"{'fit % q/r/ay/az':>18}  {'bounds':<14}"
          + (f"{'LP: Cza':>9}{'Cma':>9}{'f_alpha':>8}{'fit % q/r/ay/az':>18}" if lp else ""))
    for r in results:
        if "reference" not in r:
            continue
        f = r["reference"]
        fnr = r["f_nonrolling_hz"][0] if r.get("f_nonrolling_hz") else float("nan")
        fa = f"{f['f_alpha_hz']:.2f}" if f["f_alpha_hz"] else "-"
        fp = "/".join(f"{v:.0f}" for v in f["fit_percent"].values())
        bnd = ",".join(w.replace("at a bound: ", "") for w in f["at_bound"]) or "-"
        line = (f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}{f['Cza']['value']:9.3g}{f['Cma']['value']:9.4g}"
                f"{f['Cmq']['value']:9.3g}{f['dimensional']['M_alpha']:10.4g}{fa:>8}{fnr:6.2f}{fp:>18}  {bnd:<14}")
        if "reference_lowpass" in r:
            g = r["reference_lowpass"]
            ga = f"{g['f_alpha_hz']:.2f}" if g["f_alpha_hz"] else "-"
            line += (f"{g['Cza']['value']:9.3g}{g['Cma']['value']:9.4g}{ga:>8}"
                     f"{'/'.join(f'{v:.0f}' for v in g['fit_percent'].values()):>18}")
        print(line + (" COLLAPSED" if f["collapsed"] else ""))

    print("\nphysics: stiffness per unit dynamic pressure and frequency against dynamic pressure")
    print(f"{'span (s)':<12}{'Mach':>6}{'qbar kPa':>10}{'M_a/qbar: base':>16}{'reference':>11}{'auto':>8}"
          f"{'f_alpha: base':>15}{'reference':>11}{'auto':>8}{'f measured':>12}")
    for r in results:
        if "base" not in r:
            continue
        c = r["cond"]
        mb = r["base"]["dimensional"]["M_alpha"] / c["qbar"] * 1e3
        ma = r["auto"]["final"]["dimensional"]["M_alpha"] / c["qbar"] * 1e3 if "auto" in r else float("nan")
        fb = r["base"]["f_alpha_hz"]
        fa = r["auto"]["final"]["f_alpha_hz"] if "auto" in r else None
        fm = r["f_nonrolling_hz"][0] if r.get("f_nonrolling_hz") else float("nan")
        mr = r["reference"]["dimensional"]["M_alpha"] / c["qbar"] * 1e3 if "reference" in r else float("nan")
        fr = r["reference"]["f_alpha_hz"] if "reference" in r else None
        print(f"{r['window'][0]:5.1f}-{r['window'][1]:<6.1f}{c['mach']:6.2f}{c['qbar'] / 1e3:10.2f}{mb:16.3g}{mr:11.3g}"
              f"{ma:8.3g}{(fb or float('nan')):15.2f}{(fr or float('nan')):11.2f}{(fa or float('nan')):8.2f}{fm:12.2f}")
    print("  (M_a/qbar in 1/(s^2 kPa); f_alpha = sqrt(-M_alpha)/2pi; f measured = strongest body-axis peak of "
          "q + i r moved to non-rolling axes, |f_body + p/2pi|)")
    tally: dict = {}
    for r in results:
        for st in r.get("auto", {}).get("steps", [])[1:]:
            tally[st["added"]] = tally.get(st["added"], 0) + 1
    if tally:
        n_auto = sum(1 for r in results if "auto" in r)
        print(f"\nauto added, over {n_auto} windows: "
              + ", ".join(f"{k} x{v}" for k, v in sorted(tally.items(), key=lambda kv: -kv[1])))
    warned = {}
    for r in results:
        for w, k in r.get("runtime_warnings", {}).items():
            warned.setdefault(w, []).append(f"{r['window'][0]:g}-{r['window'][1]:g} s (x{k})")
    for w, where in warned.items():
        print(f"runtime warning: {w}: {', '.join(where)}")

    if offsets:
        print_offsets(offsets)

    if hand:
        print(f"\nhandedness: model {HANDEDNESS_MODEL} on the chosen axes and on their mirror image (p -> -p)")
        print(f"{'span (s)':<12}{'logL chosen':>13}{'Cma':>9}{'logL mirror':>13}{'Cma':>9}{'dlogL':>9}")
        for h in hand:
            c, m = h["fits"].get("chosen", {}), h["fits"].get("mirror", {})
            if "ll" not in c or "ll" not in m:
                print(f"{h['window'][0]:5.1f}-{h['window'][1]:<6.1f} error {c.get('error') or m.get('error')}")
                continue
            fl = lambda d: ("*" if d["collapsed"] else "") + ("!" if not d["converged"] else "")
            print(f"{h['window'][0]:5.1f}-{h['window'][1]:<6.1f}{c['ll']:13.1f}{c['Cma']:8.2f}{fl(c):1}"
                  f"{m['ll']:13.1f}{m['Cma']:8.2f}{fl(m):1}{c['ll'] - m['ll']:9.1f}")
        print("  (* collapsed to Cma, Cza ~ 0; ! not converged; dlogL > 0 favours the chosen axes)")


def offset_regression(flight: logs.Flight, t0: float, t1: float, span: float = 1.0) -> dict:
    """What the steady lateral offsets follow over the coast, window by window (1 s means).

    Accelerometers a radial distance ``(y_a, z_a)`` off the spin axis sense
    ``ay = -p^2 y_a - p' z_a``, ``az = -p^2 z_a + p' y_a`` (centripetal and
    tangential), plus any constant bias; gyros whose axes are tilted from the
    body axes by small angles read ``q = e_q p`` (+ bias).  Both offsets change
    with ``p`` along the flight, which a constant bias cannot follow.
    """
    t, y = flight.imu_t, flight.imu
    p = np.interp(t, flight.flight_t, flight.flight[:, 2])
    rows = []
    for a in np.arange(t0, t1 - span + 1e-9, span):
        m = (t >= a) & (t < a + span)
        rows.append([np.mean(p[m]), np.mean(p[m] ** 2), np.polyfit(t[m], p[m], 1)[0], *np.mean(y[m], axis=0)])
    A = np.array(rows)
    n = len(A)
    X = np.zeros((2 * n, 4))
    Y = np.concatenate([A[:, 5], A[:, 6]])
    X[:n, 0], X[:n, 1], X[:n, 2] = -A[:, 1], -A[:, 2], 1.0
    X[n:, 0], X[n:, 1], X[n:, 3] = A[:, 2], -A[:, 1], 1.0
    c, *_ = np.linalg.lstsq(X, Y, rcond=None)
    bias_only = np.sqrt(np.mean((Y - np.concatenate([np.full(n, A[:, 5].mean()), np.full(n, A[:, 6].mean())])) ** 2))
    out = {"window": [t0, t1], "windows": n, "y_a": c[0], "z_a": c[1], "bias": [c[2], c[3]],
           "rms": float(np.sqrt(np.mean((X @ c - Y) ** 2))), "rms_bias_only": float(bias_only),
           "accel_range": [float(np.min(np.hypot(A[:, 5], A[:, 6]))), float(np.max(np.hypot(A[:, 5], A[:, 6])))],
           "p_range": [float(A[:, 0].min()), float(A[:, 0].max())]}
    for k, name in ((3, "q"), (4, "r")):
        g = np.polyfit(A[:, 0], A[:, k], 1)
        out[f"{name}_tilt"] = g[0]
        out[f"{name}_bias"] = g[1]
        out[f"{name}_rms"] = float(np.std(np.polyval(g, A[:, 0]) - A[:, k]))
        out[f"{name}_rms_bias_only"] = float(np.std(A[:, k]))
    return out


def print_offsets(o):
    print(f"\nsteady offsets over {o['window'][0]:g}-{o['window'][1]:g} s ({o['windows']} one-second means; "
          f"p {o['p_range'][0]:.1f} .. {o['p_range'][1]:.1f} rad/s, |lateral accel| "
          f"{o['accel_range'][0]:.2f} .. {o['accel_range'][1]:.2f} m/s^2)")
    print(f"  accelerometers: radial offset y_a {o['y_a'] * 100:.2f} cm, z_a {o['z_a'] * 100:.2f} cm "
          f"(radius {np.hypot(o['y_a'], o['z_a']) * 100:.2f} cm), bias {o['bias'][0]:.2f}, {o['bias'][1]:.2f} m/s^2; "
          f"rms misfit {o['rms']:.3f} m/s^2 (a constant bias alone: {o['rms_bias_only']:.3f})")
    print(f"  gyros: q = {o['q_tilt']:.4f} p {o['q_bias']:+.4f} (rms {o['q_rms']:.4f}; bias alone {o['q_rms_bias_only']:.4f}), "
          f"r = {o['r_tilt']:.4f} p {o['r_bias']:+.4f} (rms {o['r_rms']:.4f}; bias alone {o['r_rms_bias_only']:.4f}) rad/s")


OFFSET_SPANS = {"irec": (15.0, 38.0)}   # subsonic coast; PSAS spins too slowly (p^2 < 1) to tell


def pad_noise(name):
    """Standard deviation of the lateral channels on the pad (before release), in the body axes."""
    from replay.csv_import import read_table
    if name == "psas":
        a = read_table(logs.REAL_DIR / logs.PSAS_IMU)
        t = a.numbers("t_s")
        m = (t > -4.0) & (t < -0.5)
        y = np.column_stack([a.numbers("gyro_y_dps") * logs.DEG, a.numbers("gyro_z_dps") * logs.DEG,
                             a.numbers("acc_y_mps2"), a.numbers("acc_z_mps2")])
    else:
        d = read_table(logs.REAL_DIR / logs.IREC_LOG)
        m = d.numbers("time") < -0.02
        y = np.column_stack([d.numbers("gyro_pitch") * logs.DEG, d.numbers("gyro_yaw") * logs.DEG,
                             d.numbers("accel_y"), d.numbers("accel_z")])
    from estimator.fitting.noise import noise_floor
    fl = noise_floor(y[m])
    return {c: (float(np.std(y[m, i])), float(fl[i])) for i, c in enumerate(CHANNELS)}


# ----------------------------------------------------------------------------- main


def _result(get, job):
    """A job's result, or a record of its exception (one failing window must not end the run)."""
    try:
        return get()
    except Exception as exc:
        return {"flight": job["flight"], "window": list(job["window"]), "cond": job.get("cond", {}),
                "fits": {}, "error": f"worker: {type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flight", choices=("psas", "irec", "all"), default="all")
    ap.add_argument("--quick", action="store_true", help="two windows per flight")
    ap.add_argument("--max-steps", type=int, default=4, help="most effects auto may add (default 4)")
    ap.add_argument("--budget", type=float, default=90.0, help="seconds of auto per window before it is stopped")
    ap.add_argument("--uncapped", action="store_true",
                    help="let auto add nonlinear effects and run past the budget (takes much longer)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-cli", action="store_true", help="skip the spinfit CLI cross-check")
    ap.add_argument("--json", metavar="OUT.json", help="write all results (outside the repository only)")
    ap.add_argument("--keep", metavar="DIR", help="keep the converted recordings in DIR (outside the repository "
                    "only), e.g. to rerun a window with the spinfit CLI")
    args = ap.parse_args(argv)

    have = logs.available()
    if not have:
        print(f"real_flights: no flight logs in {logs.REAL_DIR} (set SPINFIT_REAL_DIR); skipped")
        return 0
    for opt in ("json", "keep"):
        value = getattr(args, opt)
        if value and Path(value).resolve().is_relative_to(REPO):
            print(f"real_flights: --{opt} {value} is inside the repository; the logs' derived data stay out of it")
            return 2
    names = [n for n in ("psas", "irec") if n in have and args.flight in (n, "all")]
    t_total = time.perf_counter()
    import platform
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}; workers {args.workers}; auto: max {args.max_steps} steps"
          + ("" if args.uncapped else f", budget {args.budget:.0f} s/window, stops before nonlinear effects"))
    all_out = {}
    with tempfile.TemporaryDirectory(prefix="spinfit-real-") as tmp_dir:
        tmp = tmp_dir
        if args.keep:
            Path(args.keep).mkdir(parents=True, exist_ok=True)
            tmp = args.keep
        flights, jobs, hjobs, paths = {}, [], [], {}
        for n in names:
            t0 = time.perf_counter()
            f = logs.load_psas() if n == "psas" else logs.load_irec()
            mirror = logs.load_psas(flip_handedness=True) if n == "psas" else logs.load_irec(mirror=False)
            path = f.write(Path(tmp) / f"{n}.mcap")
            mpath = mirror.write(Path(tmp) / f"{n}_mirror.mcap")
            flights[n], paths[n] = f, path
            print(f"{n}: converted in {time.perf_counter() - t0:.1f} s -> {path.name} "
                  f"({path.stat().st_size / 1e6:.2f} MB, {f.imu_t.size} IMU, {f.flight_t.size} flight messages)")
            wins = QUICK[n] if args.quick else WINDOWS[n]
            for a, b, with_auto in wins:
                jobs.append({"flight": n, "path": str(path), "window": (a, b), "vehicle": f.vehicle,
                             "cond": f.condition(a, b), "max_steps": args.max_steps, "auto": with_auto,
                             "budget": args.budget, "uncapped": args.uncapped, "lowpass": n == "psas",
                             "cost": (b - a) * (800 if n == "psas" else 100) * (5 if with_auto else 1)})
            for w in (HANDEDNESS[n][:2] if args.quick else HANDEDNESS[n]):
                hjobs.append({"flight": n, "window": w, "path": str(path), "mirror_path": str(mpath),
                              "vehicle": f.vehicle})
        t0 = time.perf_counter()
        if args.workers > 1:
            with ProcessPoolExecutor(max_workers=args.workers) as pool:
                order = sorted(range(len(jobs)), key=lambda i: -jobs[i]["cost"])   # longest first
                fut = {i: pool.submit(run_window, jobs[i]) for i in order}
                hfut = [pool.submit(run_handedness, j) for j in hjobs]
                res = [_result(fut[i].result, jobs[i]) for i in range(len(jobs))]
                hand = [_result(h.result, j) for h, j in zip(hfut, hjobs)]
        else:
            res = [_result(lambda j=j: run_window(j), j) for j in jobs]
            hand = [_result(lambda j=j: run_handedness(j), j) for j in hjobs]
        t_windows = time.perf_counter() - t0
        foreign = [foreign_writer_check(flights[n], Path(tmp), paths[n]) for n in names]
        cli = []
        if not args.no_cli:
            for n in names:
                w = [(a, b) for a, b, au in (QUICK[n] if args.quick else WINDOWS[n]) if au][0 if n == "psas" else -1]
                api = next((r for r in res if r["flight"] == n and tuple(r["window"]) == tuple(w)), None)
                cli.append(cli_check(n, paths[n], w, api, with_auto=(n == "irec")))
        for n in names:
            off = offset_regression(flights[n], *OFFSET_SPANS[n]) if n in OFFSET_SPANS else None
            report(flights[n], [r for r in res if r["flight"] == n],
                   [h for h in hand if h["flight"] == n], pad_noise(n), off)
            all_out[n] = {"windows": [r for r in res if r["flight"] == n],
                          "handedness": [h for h in hand if h["flight"] == n], "offsets": off}
    print("\nanother writer: each flight also written by the plain mcap library (no compression, own schemas, "
          "extra fields, /flight before /imu)")
    for fc in foreign:
        print(f"  {fc['flight']}: read {fc['good']}, skipped {fc['bad'] or 'nothing'}; report {fc['report'] or 'clean'}; "
              f"same arrays as spinfit's own file: {fc['same_shape'] and fc.get('max_diff') == 0.0} "
              f"(max difference {fc.get('max_diff')}); same vehicle: {fc['vehicle_equal']}")
    all_out["foreign_writer"] = foreign
    if cli:
        print("\nCLI cross-check (spinfit on the converted MCAP files, in a subprocess)")
        for c in cli:
            line = (f"  {c['flight']} {c['window'][0]}-{c['window'][1]} s: spinfit fit rc {c['fit_rc']}, "
                    f"{c['fit_seconds']:.1f} s")
            if "fit_Cma" in c:
                line += f", Cma {c['fit_Cma']:.5g}, same as the API from spinfit's start: {c.get('fit_matches_api')}"
                line += f", read report {c['fit_read_report']}"
            else:
                line += f", {c.get('fit_parse_error')}"
            if "diag_rc" in c:
                line += (f"; spinfit diagnose --auto --max-steps 1 rc {c['diag_rc']}, {c['diag_seconds']:.1f} s, "
                         f"effects {c.get('diag_effects')}, adequate {c.get('diag_adequate')}"
                         + (f" {c['diag_parse_error']}" if "diag_parse_error" in c else ""))
            print(line)
        all_out["cli"] = cli
    total = time.perf_counter() - t_total
    busy = sum(r.get("seconds", 0.0) for r in res)
    print(f"\nruntime: {total:.1f} s in all ({t_windows:.1f} s for the windows on {args.workers} workers, "
          f"{busy:.1f} s of window work)")
    if args.json:
        Path(args.json).write_text(json.dumps(all_out, indent=1, default=float))
        print(f"results written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
