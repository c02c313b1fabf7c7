"""Benchmark 9b: output error and filter error along the two real coasts (issue 21's real-flight check).

Each log is imported with its preset (``spinfit import csv``, as ``docs/real-flights.md``
does, into a temporary folder: nothing read from the logs is written inside the repository),
then every 2 s window of the coast is fitted by both methods (``estimator.history``) with the
model ``gyro_bias, accel_bias`` and the pitch damping ``Cmq`` free; filter error twice, with both
kinds of process noise (gusts and the moment disturbance) and with the gusts alone.  Printed per window: Mach,
``Cma`` and ``Cmq`` with their sigmas, whether the fit converged and its warnings; per method:
the windows without a warning, those of them with ``Cmq < 0``, and the median reported sigma of
``Cma`` over the scatter of ``Cma`` between neighbouring windows (successive differences over
``sqrt 2``: the window-to-window scatter at similar Mach number).

``--decimate N`` low-passes each channel at 0.8 of the new Nyquist frequency and keeps every N-th
sample first (:func:`estimator.decimation.decimated`, what ``spinfit import csv --decimate N``
does): the noise left nearly white at the new rate.  ``--window S``: windows of S s, S apart.

Then, per window of the filter-error fit with both kinds of process noise, why ``Cmq`` goes where it
does: the net decay rate of the weathercock mode the fit implies, ``-(M_q + Z_alpha / V) / 2``
(1/s, :func:`estimator.windows.along.mode_decay`; the lift's damping ``Z_alpha / V`` is held by the
accelerometers, so ``Cmq`` is what sets the decay), the ``Cmq`` at which that decay is zero, and
the process noise estimated.  ``--profile C`` refits every window by filter error with ``Cmq`` fixed at ``C``
and prints how much the negative log-likelihood rises.  For PSAS, the roll loop: in each window,
band-passed around the lateral rates' peak, the roll rate's oscillation over that of the lateral
rates and the commanded canard angle's oscillation, with its phase against the roll rate's (read
from the log's ``canard_cmd_deg`` column, which the import does not keep); and how steady the
envelope is (:func:`steadiness`) against a damped oscillation that random noise keeps going.

Run: ``python benchmarks/filter_error_real.py [--flight irec|psas] [--decimate 8] [--window 2] [--profile -1000]``
(the logs from ``$SPINFIT_REAL_DIR``, by default ``/work/shared/real``; without them it prints
one line and exits 0).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _common import machine  # noqa: E402  (first: it sets OPENBLAS_NUM_THREADS)
import numpy as np  # noqa: E402

from scipy import integrate, signal  # noqa: E402

from estimator import FlightData, Model, fit, history  # noqa: E402
from estimator.decimation import decimated  # noqa: E402
from estimator.windows.along import coast_windows  # noqa: E402
from replay import read_recording  # noqa: E402
from service.cli import main  # noqa: E402

REAL = Path(os.environ.get("SPINFIT_REAL_DIR", "/work/shared/real"))
FLIGHTS = {
    "irec": {"files": ["issuiuc-irec2023/irec_2023_easymega.csv"], "args": ["--preset", "altos"],
             "span": (5.95, 33.95),
             "vehicle": {"mass": 30.0, "inertia_lateral": 30.0, "inertia_roll": 0.17, "diameter": 0.157,
                         "ref_area": 0.019359279329255}},
    "psas": {"files": ["psas-launch12/L12_adis16405_819Hz_decoded.csv",
                       "psas-launch12/2015-07-19_ARTS2_Flight_Data_Interpreted_Data.csv"],
             "args": ["--preset", "psas-adis16405", "--site-elevation", "1389"], "span": (8.0, 24.0),
             "vehicle": {"mass": 27.0, "inertia_lateral": 24.0, "inertia_roll": 0.12, "diameter": 0.14,
                         "ref_area": 0.015393804002589986}},
}
VARIANTS = {"output-error": ("output-error", ("gusts", "moment")),   # (no process noise: ignored)
            "filter-error": ("filter-error", ("gusts", "moment")),
            "filter-error, gusts": ("filter-error", ("gusts",))}
"""Label -> (method, the process noise estimated)."""


def imported(name: str, folder: Path) -> FlightData:
    f = FLIGHTS[name]
    vehicle = folder / f"{name}.json"
    vehicle.write_text(json.dumps(f["vehicle"]))
    out = folder / f"{name}.mcap"
    with contextlib.redirect_stderr(io.StringIO()):
        code = main(["import", "csv", *(str(REAL / p) for p in f["files"]), *f["args"], "--vehicle", str(vehicle),
                     "-o", str(out)])
    if code != 0:
        raise SystemExit(f"spinfit import csv failed on {name} ({code})")
    a, b = f["span"]
    return read_recording(out).flight_data(start=a, end=b)


def summary(windows) -> dict:
    clean = [w for w in windows if not w.warnings]
    cma = np.array([w.parameters["Cma"][0] for w in windows])
    sig = np.array([w.parameters["Cma"][1] or np.nan for w in windows])
    scatter = float(np.median(np.abs(np.diff(cma))) / np.sqrt(2)) if cma.size > 1 else float("nan")
    return {"windows": len(windows), "clean": len(clean),
            "clean_cmq_negative": sum(w.parameters["Cmq"][0] < 0 for w in clean),
            "converged": sum(w.converged for w in windows),
            "cma_sigma_over_scatter": float(np.nanmedian(sig) / scatter) if scatter > 0 else float("nan")}


def decay(w) -> tuple[float, float, float]:
    """The weathercock mode's net decay rate (1/s, :func:`estimator.windows.along.mode_decay`) of a
    fitted window, its sigma, and the ``Cmq`` at which the decay would be zero."""
    (mq, _), (za, _) = w.derivatives["M_q"], w.derivatives["Z_alpha"]
    rate, sigma = w.derivatives["decay"]
    cmq = w.parameters["Cmq"][0]
    per_cmq = mq / cmq if cmq else float("nan")
    return rate, sigma or 0.0, -(za / w.V) / per_cmq


def roll_loop(window: float) -> None:
    """PSAS's roll loop along the coast, from the raw log (see the module docstring)."""
    path = REAL / FLIGHTS["psas"]["files"][0]
    cols = ("t_s", "gyro_x_dps", "gyro_y_dps", "gyro_z_dps", "canard_cmd_deg")
    head = path.open().readline().strip().split(",")
    raw = np.loadtxt(path, delimiter=",", skiprows=1, usecols=[head.index(c) for c in cols])
    a, b = FLIGHTS["psas"]["span"]
    fs = 200.0
    t = np.arange(a - 1.0, b + 1.0, 1.0 / fs)
    p, q, r, canard = (np.interp(t, raw[:, 0], raw[:, i]) for i in range(1, 5))
    p, q, r = np.radians(p), np.radians(q), np.radians(r)
    print(f"\npsas roll loop ({window:g} s windows, raw log resampled at {fs:.0f} Hz, band 0.6-1.5 x the lateral "
          "rates' peak): peak (Hz), roll-rate over lateral-rate oscillation, canard oscillation (deg), its phase "
          "against the roll rate's (deg), the mean canard angle (deg)")
    for start in np.arange(a, b - 1e-9, window):
        k = (t >= start) & (t < start + window)
        f, P = signal.welch(q[k] - q[k].mean(), fs, nperseg=int(k.sum()))
        P = P + signal.welch(r[k] - r[k].mean(), fs, nperseg=int(k.sum()))[1]
        peak = float(f[1 + np.argmax(P[1:int(10.0 / (f[1] - f[0]))])])
        sos = signal.butter(2, [0.6 * peak, 1.5 * peak], btype="band", fs=fs, output="sos")
        band = [signal.sosfiltfilt(sos, x - x.mean())[k] for x in (p, q, r, canard)]
        zp, zc = signal.hilbert(band[0]), signal.hilbert(band[3])
        lateral = np.sqrt(np.mean(band[1] ** 2 + band[2] ** 2))
        print(f"{start:6.2f} {peak:5.2f} Hz  p / lateral {np.sqrt(2 * np.mean(band[0] ** 2)) / lateral:5.2f}  "
              f"canard {np.sqrt(2 * np.mean(band[3] ** 2)):6.3f} deg  phase {np.degrees(np.angle(np.mean(zc * zp.conj()))):+5.0f}  "
              f"mean {np.mean(canard[k]):5.2f} deg")
    steadiness(t, p, q, r, fs)


STEADY = (14.5, 22.5)
"""The span of PSAS's coast whose envelope :func:`steadiness` measures (s): after the swing settles."""


def steadiness(t, p, q, r, fs, runs=4000, seed=0) -> None:
    """How steady PSAS's envelope is, against a damped oscillation that random noise keeps going.

    The lateral rates in non-rolling axes, band-passed at 0.3-4 Hz; their rms over each half
    second of :data:`STEADY`; the largest over the smallest.  Beside it, the same ratio for a
    stationary randomly driven oscillator (one arm at 0.9 Hz, white complex forcing) at several
    net decay rates: the median over ``runs`` runs, and the fraction as steady as the log.
    """
    roll = integrate.cumulative_trapezoid(p, dx=1.0 / fs, initial=0.0)
    xi = (q + 1j * r) * np.exp(1j * roll)
    sos = signal.butter(2, [0.3, 4.0], btype="band", fs=fs, output="sos")
    xi = signal.sosfiltfilt(sos, xi.real) + 1j * signal.sosfiltfilt(sos, xi.imag)
    block = int(0.5 * fs)
    k = (t >= STEADY[0]) & (t < STEADY[1])
    n = int(k.sum()) // block * block
    env = np.sqrt(np.mean(np.abs(xi[k][:n].reshape(-1, block)) ** 2, axis=1))
    ratio = float(env.max() / env.min())
    print(f"psas envelope {STEADY[0]:g}-{STEADY[1]:g} s: {env.size} half-second rms {env.min():.3f}-{env.max():.3f} rad/s, "
          f"largest over smallest {ratio:.2f}")
    rng = np.random.default_rng(seed)
    for rate in (0.43, 0.2, 0.1, 0.05):
        a = np.exp((-rate + 2j * np.pi * 0.9) / fs)
        x = (rng.standard_normal(runs) + 1j * rng.standard_normal(runs)) / np.sqrt(2)    # stationary start
        out = np.empty((n, runs))
        for i in range(n):
            x = a * x + np.sqrt(1 - abs(a) ** 2) * (rng.standard_normal(runs) + 1j * rng.standard_normal(runs)) / np.sqrt(2)
            out[i] = np.abs(x)
        sim = np.sqrt(np.mean(out.reshape(-1, block, runs) ** 2, axis=1))
        sim_ratio = sim.max(axis=0) / sim.min(axis=0)
        print(f"  randomly driven, net decay {rate:g} 1/s: median ratio {np.median(sim_ratio):.2f}, "
              f"{np.mean(sim_ratio <= ratio):.4f} of {runs} runs as steady")


def run(name: str, every: int, window: float = 2.0, profile: float | None = None) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        data = decimated(imported(name, Path(tmp)), every)
    model = Model(["gyro_bias", "accel_bias"])
    template = model.default_parameters()
    rate = 1.0 / float(np.median(np.diff(data.t)))
    print(f"\n{name}: {data.t[0]:.2f} - {data.t[-1]:.2f} s, {data.n} samples ({rate:.0f} Hz"
          + (f", low-passed and decimated {every}x" if every > 1 else "") + f"), {window:g} s windows, "
          f"model {model}, Cmq free")
    results = {}
    seconds = {}
    for label, (method, kinds) in VARIANTS.items():
        t0 = time.perf_counter()
        results[label] = history(model, template, data, window, window, method=method, process_noise=kinds)
        seconds[label] = time.perf_counter() - t0
    print(f"{'start':>6} {'Mach':>5} | " + " | ".join(f"{m + ': Cma, Cmq, converged, warnings':<58}" for m in VARIANTS))
    for ws in zip(*(results[m] for m in VARIANTS)):
        cells = []
        for w in ws:
            (a, sa, _), (q, sq, _) = w.parameters["Cma"], w.parameters["Cmq"]
            cells.append(f"{a:8.2f} ±{sa or 0:<6.2g} {q:9.1f} ±{sq or 0:<7.2g} {'yes' if w.converged else 'no':>3} "
                         f"{len(w.warnings):>2}")
        print(f"{ws[0].start:6.2f} {ws[0].mach:5.2f} | " + " | ".join(f"{c:<58}" for c in cells))
    for m in VARIANTS:
        s = summary(results[m])
        print(f"{m}: {seconds[m]:.0f} s, {s['windows']} windows, {s['converged']} converged, {s['clean']} without a warning "
              f"({s['clean_cmq_negative']} of them with Cmq < 0); Cma sigma / window-to-window scatter "
              f"{s['cma_sigma_over_scatter']:.3g} (median)")
    for m in VARIANTS:
        reasons = {}
        for w in results[m]:
            for text in w.warnings:
                key = text.split(":")[0].split(" = ")[0]
                reasons[key] = reasons.get(key, 0) + 1
        print(f"{m} warnings: " + ("; ".join(f"{k} ({v})" for k, v in sorted(reasons.items())) or "none"))
    label = "filter-error"
    print(f"\n{label}, per window: the mode's net decay (1/s), the Cmq of zero decay, the process noise"
          + (f"; and with Cmq fixed at {profile:g}: the rise in -log L, its net decay and q_moment" if profile is not None else ""))
    grid = list(coast_windows(data, window, window)) if profile is not None else [None] * len(results[label])
    for w, span in zip(results[label], grid):
        if not w.parameters:
            print(f"{w.start:6.2f} not fitted")
            continue
        rate, sigma, zero = decay(w)
        noise = {n: w.parameters[n][0] for n in ("gust_variance", "gust_tau", "q_moment") if n in w.parameters}
        line = (f"{w.start:6.2f}  Cmq {w.parameters['Cmq'][0]:8.0f}  decay {rate:+.3f} ±{sigma:.3f}  zero at Cmq {zero:6.0f}  "
                + "  ".join(f"{n} {v:.2g}" for n, v in noise.items()))
        if span is not None:
            free = fit(model, span, template, method="filter-error")
            held = fit(model, span, template.fixed("Cmq", profile), method="filter-error")
            za, mq_per = w.derivatives["Z_alpha"][0] / w.V, w.derivatives["M_q"][0] / w.parameters["Cmq"][0]
            line += (f"  | free {free.value('Cmq'):6.0f}, fixed: +{held.cost - free.cost:.1f}, decay "
                     f"{-(za + mq_per * profile) / 2:+.3f}, q_moment {held.value('q_moment'):.2g}")
        print(line)
    if name == "psas":
        roll_loop(window)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight", choices=sorted(FLIGHTS), action="append")
    ap.add_argument("--decimate", type=int, default=1, metavar="N")
    ap.add_argument("--window", type=float, default=2.0, metavar="S", help="window length and spacing (s)")
    ap.add_argument("--profile", type=float, metavar="CMQ", help="also refit each window with Cmq fixed at CMQ")
    args = ap.parse_args()
    if not REAL.is_dir():
        print(f"the real logs are not here ({REAL}): set SPINFIT_REAL_DIR")
        raise SystemExit(0)
    print(machine())
    for name in args.flight or sorted(FLIGHTS):
        run(name, args.decimate, args.window, args.profile)
