"""Benchmark 11: ``spinfit batch`` on dask.distributed against a plain loop (issue 24).

Two workloads of the batch's own tasks (:mod:`service.batch.tasks`):

- ``flights``: Table 1 simulated flights over a sweep of gyro_wn (the instrument scheme, output
  error, one seed each): each task simulates a flight and fits it.
- ``fits``: fits of the bundled 0.1 s Table 1 recording (the three instruments known): short
  tasks, where the overhead shows.  (Their figures: benchmarks/README.md.)

Each workload runs as a plain loop in this process (``perform(task)`` one after the other),
then through a LocalCluster of one and of two single-threaded worker processes (the tasks
streamed by :func:`service.batch.runner.run_tasks` into a results file, as ``spinfit batch``
does).  Printed: the cluster's start, each run's wall time, the speed-up from one worker to
two, and the overhead per task of one worker against the loop (``(wall - loop) / tasks``).

Run: ``python benchmarks/batch.py [--flights 24] [--fits 120] [--repeat 2]``
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _common import machine  # noqa: E402  (first: it sets OPENBLAS_NUM_THREADS)

from recordings import bundled  # noqa: E402
from service.batch.plan import flight_tasks, recording_tasks  # noqa: E402
from service.batch.runner import Outcome, run_tasks  # noqa: E402
from service.batch.store import ResultStore  # noqa: E402
from service.batch.sweep import axes  # noqa: E402
from service.batch.tasks import ModelOptions, perform  # noqa: E402

MODEL = ModelOptions(effects="trim,gyro_dynamics,accel_dynamics",
                     fix=("gyro_wn,gyro_zeta,accel_wn,accel_zeta", "Cmq=-20,Cy0=0,Cz0=0"))


def workloads(flights: int, fits: int) -> dict:
    scenario = json.loads(bundled("scenarios/table1.json").read_text())
    sweep = axes(scenario, [f"gyro_wn=100:1000:{flights}"])
    out = {"flights": flight_tasks(scenario, sweep, 1, True, ("instrument",), ("output-error",), "bench")}
    # the same recording under many names: one task each (links, so the keys differ)
    folder = Path(tempfile.mkdtemp())
    paths = []
    for i in range(fits):
        p = folder / f"t1_{i:04d}.mcap"
        p.symlink_to(bundled("table1_noisy.mcap"))
        paths.append(str(p))
    out["fits"] = recording_tasks(paths, "fit", MODEL, "bench")
    return out


def loop(tasks) -> float:
    t0 = time.perf_counter()
    for task in tasks:
        rows = perform(task)
        assert rows[0]["error"] is None, rows[0]["error"]
    return time.perf_counter() - t0


def on_cluster(client, tasks, name: str) -> float:
    with tempfile.TemporaryDirectory() as folder:
        store = ResultStore(Path(folder) / "r.parquet", {"command": name})
        outcome = Outcome(total=len(tasks), skipped=0)
        t0 = time.perf_counter()
        run_tasks(client, tasks, store, outcome, name)
        table = store.merge()
        wall = time.perf_counter() - t0
        assert outcome.computed == len(tasks) and outcome.failed == 0 and table.num_rows == len(tasks)
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flights", type=int, default=24)
    ap.add_argument("--fits", type=int, default=120)
    ap.add_argument("--repeat", type=int, default=2, help="runs of each, the best kept")
    a = ap.parse_args()
    from distributed import Client, LocalCluster
    print(f"# {machine()}; load average {os.getloadavg()[0]:.2f} at the start (the other processes' share)")
    work = workloads(a.flights, a.fits)
    for task in (work["flights"][0], work["fits"][0]):
        perform(task)                                  # imports and caches warm in this process
    loops = {name: min(loop(tasks) for _ in range(a.repeat)) for name, tasks in work.items()}
    walls, starts = {}, {}
    for n in (1, 2):
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster)
        starts[n] = time.perf_counter() - t0
        try:
            for name in work:                          # warm the workers: their first task imports numpy, scipy
                on_cluster(client, work[name][: 2 * n], name)
            for name, tasks in work.items():
                walls[name, n] = min(on_cluster(client, tasks, name) for _ in range(a.repeat))
        finally:
            client.close()
            cluster.close()
    print(f"# load average {os.getloadavg()[0]:.2f} at the end")
    print(f"LocalCluster start: {starts[1]:.1f} s with one worker, {starts[2]:.1f} s with two")
    print(f"{'workload':<9}{'tasks':>6}{'loop s':>9}{'1 worker s':>12}{'2 workers s':>13}{'speed-up':>10}"
          f"{'overhead/task ms':>18}")
    for name, tasks in work.items():
        n = len(tasks)
        one, two = walls[name, 1], walls[name, 2]
        print(f"{name:<9}{n:>6}{loops[name]:>9.2f}{one:>12.2f}{two:>13.2f}{one / two:>10.2f}"
              f"{1e3 * (one - loops[name]) / n:>18.1f}")


if __name__ == "__main__":
    main()
