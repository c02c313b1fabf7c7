"""How long the diagnosis takes: the README's --auto example, one diagnose against one fit, GET /diagnosis.

    python benchmarks/diagnosis.py [--repeat 3] [--skip-auto] [--skip-service]

Figures (wall seconds, median of ``--repeat`` runs, with the spread):

1. ``spinfit diagnose recordings/long_flight.mcap --end 0.5 --auto`` as a whole process
   (imports, worker processes and all; the default ``--workers``, one per core), and with
   ``--workers 1``.
2. In-process, on the first 0.5 s of the long flight with the base model: one ``fit``; one
   ``diagnose`` of that fit (refits in this process, and in a warm pool of two worker
   processes), each timed beside a fit of its own in turn; the median of those pairs' ratios
   (the machine's speed moves between runs more than between a fit and the diagnosis after
   it); what the screen spared (candidates refitted of those tried).
3. ``GET /diagnosis`` on a 0.5 s window of ``spinfit serve --replay`` (the service as a user
   starts it), for the base model and for the model the --auto example ends with; then how
   long ``SIGINT`` takes to stop that service while a diagnosis is running.

The machine is shared: the spread says how much the load moved the figures, and the CPU
seconds of figure 2 move less than its wall seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
import urllib.request
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _common import long_flight, machine  # noqa: E402

AUTO = ["diagnose", "recordings/long_flight.mcap", "--end", "0.5", "--auto"]
FINAL = "trim,gyro_dynamics,accel_delay"      # where the --auto example ends


def spread(values) -> str:
    return f"{statistics.median(values):.2f} s (min {min(values):.2f}, max {max(values):.2f}, n={len(values)})"


def whole_process(repeat: int) -> None:
    for extra in ([], ["--workers", "1"]):
        walls = []
        for _ in range(repeat):
            t = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "service.cli", *AUTO, *extra], cwd=ROOT,
                               capture_output=True, text=True)
            walls.append(time.perf_counter() - t)
            assert p.returncode == 0, p.stderr
        steps = [line.split(":")[1].split()[1] for line in p.stdout.splitlines()
                 if line.startswith("step ") and "+" in line]
        print(f"spinfit {' '.join(AUTO + extra)}: {spread(walls)}; adds {', '.join(steps)}")


def in_process(repeat: int) -> None:
    """Each diagnosis is timed beside a fit of its own, in turn, so that both see the machine
    at the same speed; the ratio is the median of those pairs' ratios."""
    from estimator import Model, diagnose, fit
    data = long_flight().flight_data(None, None, 0.5)
    model = Model(())
    result = fit(model, data)
    diagnose(model, data, result=result)            # warm: what the first call loads or caches
    executor = ProcessPoolExecutor(2)
    list(executor.map(abs, [1, 2]))                  # warm: the workers started and imported
    runs = {"fit": [], "in this process": [], "in 2 worker processes": []}
    ratios = {"in this process": [], "in 2 worker processes": []}
    cpu = {k: [] for k in runs}
    try:
        for _ in range(repeat):
            c, t = time.process_time(), time.perf_counter()
            fit(model, data)
            f = time.perf_counter() - t
            runs["fit"].append(f)
            cpu["fit"].append(time.process_time() - c)
            for name, pool in (("in this process", None), ("in 2 worker processes", executor)):
                c, t = time.process_time(), time.perf_counter()
                d = diagnose(model, data, result=result, executor=pool)
                w = time.perf_counter() - t
                runs[name].append(w)
                cpu[name].append(time.process_time() - c)
                ratios[name].append(w / f)
    finally:
        executor.shutdown()
    print(f"fit, base model, 0.5 s window ({data.n} samples): {spread(runs['fit'])}, "
          f"CPU {statistics.median(cpu['fit']):.2f} s")
    tried = len(d.candidates)
    refitted = sum(c.refitted for c in d.candidates)
    for name in ratios:
        r = ratios[name]
        print(f"diagnose of that fit, refits {name}: {spread(runs[name])}; against the fit beside it "
              f"{statistics.median(r):.1f} x (min {min(r):.1f}, max {max(r):.1f}) (CPU in this process "
              f"{statistics.median(cpu[name]):.2f} s); {refitted} of {tried} candidates refitted, "
              f"best {d.best.effect if d.best else None}")
    walls = []
    for _ in range(repeat):
        t = time.perf_counter()
        diagnose(model, data)
        walls.append(time.perf_counter() - t)
    print(f"diagnose with its own fit, refits in this process: {spread(walls)} = "
          f"{statistics.median(walls) / statistics.median(runs['fit']):.1f} x the median fit")
    final = Model(tuple(FINAL.split(",")))
    good = fit(final, data)
    walls = []
    for _ in range(repeat):
        t = time.perf_counter()
        d = diagnose(final, data, result=good)
        walls.append(time.perf_counter() - t)
    print(f"diagnose of the adequate model ({final}), in this process: {spread(walls)}; "
          f"{sum(c.refitted for c in d.candidates)} of {len(d.candidates)} refitted, adequate {d.adequate}")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, timeout: float = 300.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.load(r)


def _serve(effects: str):
    port = _port()
    cmd = [sys.executable, "-m", "service.cli", "serve", "--replay", "recordings/long_flight.mcap", "--speed", "0",
           "--max-backlog", "1000", "--port", str(port)] + (["--effects", effects] if effects else [])
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    end = time.monotonic() + 300
    while True:
        try:
            w = _get(base + "/ingest", 5)["windows"]
            if w["fitted"] >= 8 and w["pending"] == 0:
                break
        except OSError:
            pass
        if time.monotonic() > end or p.poll() is not None:
            p.kill()
            raise RuntimeError("the service did not fit its windows")
        time.sleep(0.2)
    return p, base


def service(repeat: int) -> None:
    for effects in ("", FINAL):
        p, base = _serve(effects)
        try:
            walls = []
            for _ in range(repeat):
                t = time.perf_counter()
                d = _get(base + "/diagnosis")
                walls.append(time.perf_counter() - t)
            refitted = sum(c["refitted"] for c in d["candidates"])
            print(f"GET /diagnosis, model {effects or 'base'}, 0.5 s window: {spread(walls)}; "
                  f"{refitted} of {len(d['candidates'])} refitted, adequate {d['adequate']}")
            if not effects:
                threading.Thread(target=lambda: _quiet(base + "/diagnosis"), daemon=True).start()
                time.sleep(0.5)                      # the diagnosis is under way
                t = time.perf_counter()
                p.send_signal(signal.SIGINT)
                p.wait(60)
                print(f"SIGINT with a diagnosis running: the service exits in {time.perf_counter() - t:.2f} s")
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()


def _quiet(url):
    try:
        _get(url)
    except OSError:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-auto", action="store_true")
    ap.add_argument("--skip-service", action="store_true")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, not {args.repeat}")
    print(machine(), f"load average {os.getloadavg()[0]:.1f}")
    if not args.skip_auto:
        whole_process(args.repeat)
    in_process(args.repeat)
    if not args.skip_service:
        service(args.repeat)
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
