"""Benchmark 3: pipeline throughput.

A 10 s, 1 kHz simulated recording goes through ingest (the recording source,
as fast as it reads), the sliding-window worker (0.2 s windows every 20 ms,
``trim`` and ``gyro_dynamics`` free, every window fitted: nothing skipped),
the REST state and a Rerun ``.rrd`` file.  Prints the seconds of flight
processed per second of wall time, and the per-window fit time.

Run: ``python benchmarks/pipeline.py [--window 0.2] [--step 0.02]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import numpy as np  # noqa: E402

from _common import machine  # noqa: E402
from estimator.scenario import Scenario  # noqa: E402
from replay.scenario_file import write_simulation  # noqa: E402
from service.pipeline import build_pipeline  # noqa: E402
from service.settings import Settings  # noqa: E402

SCENARIO = {
    "name": "ten_seconds",
    "vehicle": {"mass": 10.0, "inertia_lateral": 0.5, "inertia_roll": 0.02, "diameter": 0.1,
                "ref_area": 0.007853981633974483},
    "flight": {"t": [0.0, 10.0], "V": [600.0, 380.0], "qbar": [160000.0, 50000.0], "p": [60.0, 40.0]},
    "sample_rate_hz": 1000.0, "duration_s": 10.0,
    "initial_state": {"v0": 2.0, "w0": 6.0, "q0": 3.0, "r0": -1.0},
    "truth": {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0, "Cm0": 0.002, "Cn0": -0.0015},
    "instruments": {"gyro_wn": 150.0, "gyro_zeta": 0.6},
    "effects": {"trim": {}},
    "noise_sigma": {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1},
}


def main(window: float, step: float):
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as d:
        sc = Scenario.from_dict(SCENARIO)
        rec_path = Path(d) / "ten.mcap"
        write_simulation(rec_path, sc, sc.run(seed=1))
        settings = Settings(replay=str(rec_path), speed=0.0, effects=("trim", "gyro_dynamics"),
                            fix=("Cy0", "Cz0"), window=window, step=step, max_backlog=10 ** 6,
                            rerun=f"save:{Path(d) / 'run.rrd'}", history=10 ** 6)
        pipe = build_pipeline(settings)
        t0 = time.perf_counter()
        pipe.open()
        pipe.start()
        pipe.wait_input(timeout=3600)          # the whole recording read and handed over
        pipe.finish_input(timeout=3600)        # then every window fitted
        wall = time.perf_counter() - t0
        results = pipe.worker.results(since=None, limit=10 ** 6)
        stats = pipe.worker.stats()
        state = json.dumps([r.to_dict() for r in results])    # what GET /coefficients serves
        pipe.stop()
        rrd = (Path(d) / "run.rrd").stat().st_size
    fit_s = np.array([r.summary["fit_seconds"] for r in results])
    flight = sc.duration_s
    print(f"{flight:.0f} s of flight at 1 kHz, windows of {window} s every {step * 1e3:.0f} ms: "
          f"{stats['fitted']} fitted, {stats['skipped']} skipped, {stats['failed']} failed")
    print(f"wall time {wall:.1f} s: {flight / wall:.2f} s of flight per s of wall time "
          f"({len(state) / 1e6:.1f} MB of REST state, {rrd / 1e6:.1f} MB .rrd)")
    print(f"window fit time: median {np.median(fit_s) * 1e3:.1f} ms, p95 {np.percentile(fit_s, 95) * 1e3:.1f} ms")
    jac = np.array([r.summary["iterations"] for r in results])
    evals = np.array([r.summary["evaluations"] for r in results])
    t = np.array([r.t_start for r in results])
    for name, sel in (("first 3 s", t < 3.0), ("3 s to the end", t >= 3.0)):
        print(f"  {name}: {sel.sum()} windows, median fit {np.median(fit_s[sel]) * 1e3:.1f} ms, "
              f"{jac[sel].mean():.2f} predictions with the Jacobian and {(evals - jac)[sel].mean():.2f} "
              f"without per window, {(jac[sel] == 0).sum()} windows without a Jacobian of their own")
    print(f"to keep up with real time at this step a window must fit in {step * 1e3:.0f} ms")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--window", type=float, default=0.2)
    ap.add_argument("--step", type=float, default=0.02)
    a = ap.parse_args()
    main(a.window, a.step)
