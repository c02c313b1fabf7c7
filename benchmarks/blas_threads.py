"""Benchmark 10b: a Table 1 fit through the Python API, with the API's own limit of one BLAS
thread and without it (OpenBLAS's default threads), in alternating blocks.

The API limits the BLAS libraries to one thread while it computes (``estimator/threads.py``);
without the limit OpenBLAS's threads contend on the estimator's small matrices.  Unlike the other
benchmarks this one must not set ``OPENBLAS_NUM_THREADS``: run it as
``env -u OPENBLAS_NUM_THREADS python benchmarks/blas_threads.py [--fits 20] [--rounds 3]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from threadpoolctl import threadpool_info

import estimator.threads as threads
from estimator import FlightData, Model, fit
from service.table1 import load_table1


def _case():
    sc = load_table1()
    sim = sc.run(seed=1, noisy=True)
    data = FlightData(sim.t, sim.y, sim.V, sim.qbar, sim.p, sc.vehicle)
    model = Model(["trim", "gyro_dynamics", "accel_dynamics"])
    ps = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    for k, v in sc.instruments.items():
        ps = ps.fixed(k, v)
    return model, data, ps


def block(limited: bool, model, data, ps, n: int) -> float:
    """The median wall time of ``n`` fits (s), the API's limit on or off."""
    enter, leave = threads._enter, threads._leave
    if not limited:
        threads._enter = threads._leave = lambda: None
    try:
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fit(model, data, ps)
            times.append(time.perf_counter() - t0)
    finally:
        threads._enter, threads._leave = enter, leave
    return float(np.median(times))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fits", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    blas = [f"{i['internal_api']} {i['num_threads']} threads" for i in threadpool_info() if i["user_api"] == "blas"]
    print(f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; "
          f"BLAS: {', '.join(blas)}; load {os.getloadavg()[0]:.2f}")
    case = _case()
    fit(*case[:2], case[2])                                  # warm the caches
    for r in range(args.rounds):
        on = block(True, *case, args.fits)
        off = block(False, *case, args.fits)
        print(f"round {r + 1}: one thread (the API's limit) {on * 1e3:7.1f} ms, "
              f"default threads {off * 1e3:7.1f} ms (median of {args.fits} fits)")
