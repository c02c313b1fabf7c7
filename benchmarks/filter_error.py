"""Benchmark 6: the filter-error method against output error on turbulent flights (Monte Carlo).

A rocket's 0.6 s window at constant conditions (V 500 m/s, qbar 100 kPa, spin 50 rad/s;
weathercock frequency about 5.6 Hz), rate gyros at 150 rad/s and damping 0.6 (known), MEMS
noise, and Gauss-Markov gusts on the angles of attack and sideslip (sigma 3 mrad, correlation
time 0.2 s: 100 m of air at 500 m/s), simulated by the independent simulator for every seed
and fitted by both methods.  Per coefficient (``Cza``, ``Cma``, ``Cmq``): the RMS error over
the Cramer-Rao bound (the filter-error information at the truth, with the true noise levels,
the noise parameters marginalised), the mean reported sigma over the empirical scatter, the
bias over the mean sigma, the seeds with ``Cmq`` of the true sign, and the time of one window
by each method.

``--decimate N`` fits each flight decimated N times first (:func:`estimator.decimation.decimated`:
low-passed at 0.8 of the new Nyquist frequency), as ``spinfit import csv --decimate N`` writes a
fast log; its bound then takes the noise the low-pass passes, ``BAND / N`` of each variance, as
white.

Run: ``python benchmarks/filter_error.py [--seeds 100] [--gust-sigma 0.003] [--gust-tau 0.2] [--decimate 5]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _common import machine  # noqa: E402  (first: it sets OPENBLAS_NUM_THREADS)
import numpy as np  # noqa: E402

from estimator import FlightData, FlightHistory, Model, Vehicle, fit, simulate  # noqa: E402
from estimator.decimation import BAND, decimated  # noqa: E402
from estimator.fitting.filter_error import fit_filter_error  # noqa: E402
from estimator.prediction.filter import Noise, innovations  # noqa: E402

VEHICLE = Vehicle(10.0, 0.5, 0.02, 0.1, 0.007853981633974483)
FLIGHT = FlightHistory.constant(500.0, 1.0e5, 50.0)
TRUTH = {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0, "gyro_wn": 150.0, "gyro_zeta": 0.6}
NOISE = {"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}
COEFFICIENTS = ("Cza", "Cma", "Cmq")
X0 = [2.0, 6.0, 3.0, -1.0]


def run(seeds: int, gust_sigma: float, gust_tau: float, duration: float, every: int = 1):
    t = np.arange(int(round(duration * 1000))) * 1e-3
    model = Model(["gyro_dynamics"])
    ps = model.default_parameters().fixed("gyro_wn", TRUTH["gyro_wn"]).fixed("gyro_zeta", TRUTH["gyro_zeta"])
    rows = {m: [] for m in ("oe", "fe")}
    crb, times, converged = [], {"oe": [], "fe": []}, 0
    r = np.array([NOISE[c] ** 2 for c in ("q", "r", "ay", "az")]) * (BAND / every if every > 1 else 1.0)
    for seed in range(seeds):
        sim = simulate(VEHICLE, FLIGHT, TRUTH, ["gyro_dynamics"], t, X0, noise=NOISE, seed=seed,
                       turbulence={"gust_sigma": gust_sigma, "gust_tau": gust_tau})
        data = decimated(FlightData(t, sim.y, sim.V, sim.qbar, sim.p, VEHICLE), every)
        a = time.perf_counter()
        oe = fit(model, data, ps)
        b = time.perf_counter()
        fe = fit_filter_error(oe, data)
        c = time.perf_counter()
        times["oe"].append(b - a)
        times["fe"].append(c - a)              # the filter-error fit starts from the output-error one
        converged += fe.converged
        for m, res in (("oe", oe), ("fe", fe)):
            rows[m].append([(res.value(n), res.sigma(n)) for n in COEFFICIENTS])
        # the Cramer-Rao bound at the truth: the true state at the first sample, the true noise
        truth = np.array(list(sim.x[0]) + [TRUTH[n] for n in COEFFICIENTS])
        inn = innovations(model, ps, data, truth, Noise(gust_sigma ** 2, gust_tau, 0.0, r))
        F = inn.information()
        keep = [i for i in range(F.shape[0]) if inn.names[i] not in ("q_moment",)]   # at its zero bound
        F = F[np.ix_(keep, keep)]
        names = [inn.names[i] for i in keep]
        cov = np.linalg.inv(F)
        crb.append([cov[names.index(n), names.index(n)] for n in COEFFICIENTS])
        if (seed + 1) % 10 == 0:
            print(f"  {seed + 1} seeds", file=sys.stderr, flush=True)
    return rows, np.array(crb), times, converged


def table(rows, crb, seeds):
    est = np.array(rows)                      # (seeds, coefficients, 2)
    values, sigmas = est[..., 0], est[..., 1]
    truth = np.array([TRUTH[n] for n in COEFFICIENTS])
    err = values - truth
    scatter = values.std(axis=0, ddof=1)
    out = []
    for i, n in enumerate(COEFFICIENTS):
        out.append((n, np.sqrt(np.mean(err[:, i] ** 2)) / np.sqrt(np.mean(crb[:, i])),
                    np.mean(sigmas[:, i]) / scatter[i], np.mean(err[:, i]) / np.mean(sigmas[:, i])))
    sign = int(np.sum(values[:, COEFFICIENTS.index("Cmq")] < 0))
    return out, sign


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--gust-sigma", type=float, default=0.003, help="rad")
    ap.add_argument("--gust-tau", type=float, default=0.2, help="s")
    ap.add_argument("--duration", type=float, default=0.6, help="s")
    ap.add_argument("--decimate", type=int, default=1, metavar="N")
    a = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"turbulent window: {a.duration:g} s at 1 kHz" + (f", decimated {a.decimate}x" if a.decimate > 1 else "")
          + f", gusts sigma {a.gust_sigma:g} rad, tau {a.gust_tau:g} s, "
          f"{a.seeds} seeds")
    rows, crb, times, converged = run(a.seeds, a.gust_sigma, a.gust_tau, a.duration, a.decimate)
    print(f"filter-error fits converged: {converged} of {a.seeds}")
    for m, title in (("fe", "filter error"), ("oe", "output error")):
        out, sign = table(rows[m], crb, a.seeds)
        print(f"\n{title}")
        print(f"{'':8}{'RMS err/CRB':>13}{'sigma/scatter':>15}{'bias/sigma':>12}")
        for n, e, s, b in out:
            print(f"{n:8}{e:13.3f}{s:15.3f}{b:12.3f}")
        print(f"Cmq of the true sign (negative): {sign} of {a.seeds}")
    oe, fe = np.array(times["oe"]), np.array(times["fe"])
    print(f"\none window: output error median {np.median(oe) * 1e3:.0f} ms; filter error (its output-error start "
          f"included) median {np.median(fe) * 1e3:.0f} ms; ratio median {np.median(fe / oe):.1f}, "
          f"p90 {np.percentile(fe / oe, 90):.1f}")


if __name__ == "__main__":
    main()
