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

Run: ``python benchmarks/filter_error_real.py [--flight irec|psas] [--decimate 8] [--window 2]``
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

from estimator import FlightData, Model, history  # noqa: E402
from estimator.decimation import decimated  # noqa: E402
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


def run(name: str, every: int, window: float = 2.0) -> None:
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


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight", choices=sorted(FLIGHTS), action="append")
    ap.add_argument("--decimate", type=int, default=1, metavar="N")
    ap.add_argument("--window", type=float, default=2.0, metavar="S", help="window length and spacing (s)")
    args = ap.parse_args()
    if not REAL.is_dir():
        print(f"the real logs are not here ({REAL}): set SPINFIT_REAL_DIR")
        raise SystemExit(0)
    print(machine())
    for name in args.flight or sorted(FLIGHTS):
        run(name, args.decimate, args.window)
