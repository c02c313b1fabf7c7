"""Issue 20's frequency check along the two real coasts: ``spinfit history`` as the real-flight
tests run it, with fixed 2 s windows and with ``--cycles 2``; for each, how many windows have
the fitted ``f_alpha`` within 5 % (and 15 %) of the frequency measured in the rates, how many
windows stand without a warning, and the history's wall time.

Then the envelope: in each 2 s window the stronger arm of the epicycle fitted to the rates
(:func:`estimator.windows.epicycle.epicycle`), against what an undamped vehicle's would be as the
dynamic pressure falls (the rate amplitude of a slowly varying oscillator goes as ``qbar^(1/4)``):
an envelope that does not fall below that is driven, not damped.

Run: ``python benchmarks/frequency_check.py [--flight irec|psas] [--workers N]``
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

from estimator.windows.epicycle import epicycle  # noqa: E402
from filter_error_real import FLIGHTS, REAL  # noqa: E402
from replay import read_recording  # noqa: E402
from service.cli import main  # noqa: E402

SPANS = {"irec": ["--end", "34"], "psas": ["--start", "8", "--end", "24"]}
"""The real-flight tests' coasts (tests/service/test_real_flights.py); the logs, presets and assumed
vehicles are filter_error_real.py's."""

HISTORY = ["--window", "2", "--step", "2", "--effects", "gyro_bias,accel_bias", "--fix", "Cmq=-1000", "--json"]


def quiet(argv) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        code = main(argv)
    return code, out.getvalue()


def run(name: str, workers: int) -> None:
    f = FLIGHTS[name]
    with tempfile.TemporaryDirectory() as tmp:
        vehicle = Path(tmp) / "vehicle.json"
        vehicle.write_text(json.dumps(f["vehicle"]))
        rec = str(Path(tmp) / f"{name}.mcap")
        code, _ = quiet(["import", "csv", *(str(REAL / p) for p in f["files"]), *f["args"], "--vehicle", str(vehicle),
                         "-o", rec])
        if code != 0:
            raise SystemExit(f"spinfit import csv failed on {name} ({code})")
        for label, extra in (("2 s windows", []), ("--cycles 2", ["--cycles", "2"])):
            t0 = time.perf_counter()
            code, out = quiet(["history", rec, *HISTORY, *SPANS[name], *extra, "--workers", str(workers)])
            wall = time.perf_counter() - t0
            if code != 0:
                raise SystemExit(f"spinfit history failed on {name} ({code})")
            windows = json.loads(out)["windows"]
            off = sorted(abs(w["f_alpha_hz"] / w["f_measured_hz"] - 1) for w in windows
                         if w["f_alpha_hz"] and w["f_measured_hz"])
            n = len(windows)
            print(f"{name}, {label}: {n} windows, {len(off)} measured; f_alpha within 5 %: {sum(x <= 0.05 for x in off)}"
                  f" ({100 * sum(x <= 0.05 for x in off) / n:.0f} % of the windows), within 15 %: "
                  f"{sum(x <= 0.15 for x in off)}; without a warning: {sum(not w['warnings'] for w in windows)}; "
                  f"{wall:.1f} s wall on {workers} worker(s)")
            print("    |f_alpha / f_measured - 1| sorted: " + ", ".join(f"{x:.3f}" for x in off))
            print("    windows (s): " + ", ".join(f"{w['start']:.2f}-{w['end']:.2f}" for w in windows))
        envelope(read_recording(rec), SPANS[name])


def envelope(rec, span) -> None:
    args = dict(zip(span[::2], span[1::2]))
    data = rec.flight_data()
    a = float(args.get("--start", data.t[0]))
    b = float(args.get("--end", data.t[-1]))
    rows = []
    for s in np.arange(a, b - 1.999, 2.0):
        w = rec.flight_data(start=s, end=s + 2.0)
        e = epicycle(w)
        if e is not None:
            k = int(np.argmax(e.amplitude))
            rows.append((s, float(np.mean(w.qbar)), e.amplitude[k], e.decay[k]))
    print("    envelope (window start s: qbar kPa, stronger arm rad/s, undamped from the first, decay 1/s):")
    for s, q, amp, decay in rows:
        undamped = rows[0][2] * (q / rows[0][1]) ** 0.25
        print(f"      {s:6.2f}: {q / 1e3:6.2f}  {amp:.4f}  {undamped:.4f}  {decay:+.2f}")


def cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight", choices=sorted(FLIGHTS))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if not REAL.is_dir():
        print(f"no real flight logs at {REAL} (set SPINFIT_REAL_DIR): nothing to measure")
        return
    print(machine(), f"load average {os.getloadavg()[0]:.1f}")
    for name in [args.flight] if args.flight else sorted(FLIGHTS):
        run(name, args.workers)


if __name__ == "__main__":
    cli()
