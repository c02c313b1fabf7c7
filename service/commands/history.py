"""``spinfit history``: every window of a recording fitted, the coefficients against Mach."""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from estimator.errors import DataError
from estimator.fitting.filter_error import PROCESS_NOISE_KINDS
from estimator.windows.along import history, windows_in

from .fit import add_method_argument, add_model_arguments, load

NAME = "history"
HELP = "fit every window of a recording (warm-started along the flight) and give the coefficients against Mach"


def add_arguments(p):
    add_model_arguments(p)
    add_method_argument(p)
    p.add_argument("--window", type=float, required=True, metavar="S", help="window length (s)")
    p.add_argument("--step", type=float, required=True, metavar="S", help="spacing of the windows (s)")
    p.add_argument("--cycles", type=float, metavar="N",
                   help="lengthen each window to hold at least N cycles of the oscillation measured in it "
                        "(centred on its place in the grid; for a coast whose frequency falls, e.g. 2)")
    p.add_argument("--csv", metavar="OUT.csv", help="write one row per window")
    p.add_argument("--plot", metavar="OUT.png", help="the coefficients against Mach and the frequencies against time")
    p.add_argument("--rrd", metavar="OUT.rrd", help="the same in Rerun")
    p.add_argument("--workers", type=int, default=min(os.cpu_count() or 1, 2),
                   help="processes sharing the windows (each takes a contiguous stretch, its first window cold; "
                        "default: the cores, at most 2)")


def _part(job):
    model, params, data, window, step, part, method, kinds, cycles = job
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    return history(model, params, data, window, step, part=part, method=method, process_noise=kinds, cycles=cycles)


def run_history(model, params, data, window, step, workers: int, method: str = "output-error",
                process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS, cycles: float | None = None):
    """The windows, shared among ``workers`` processes in contiguous stretches."""
    if not (window > 0 and step > 0):
        raise DataError(f"--window {window} and --step {step} must be positive")
    if cycles is not None and not cycles > 0:
        raise DataError(f"--cycles {cycles:g} must be positive")
    n = windows_in(data, window, step)
    if n == 0:
        raise DataError(f"no window of {window} s fits in {data.t[0]:.3f} - {data.t[-1]:.3f} s")
    k = max(1, min(workers, n // 4 or 1))        # a stretch holds at least 4 windows
    if k == 1:
        return history(model, params, data, window, step, method=method, process_noise=process_noise, cycles=cycles)
    edges = [round(i * n / k) for i in range(k + 1)]
    jobs = [(model, params, data, window, step, (edges[i], edges[i + 1]), method, process_noise, cycles)
            for i in range(k)]
    with ProcessPoolExecutor(max_workers=k) as pool:
        return [w for part in pool.map(_part, jobs) for w in part]


def write_csv(windows, path) -> None:
    names = sorted({n for w in windows for n in w.parameters})
    derivs = sorted({n for w in windows for n in w.derivatives})
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["start", "end", "mach", "qbar", "V", "p", "f_alpha_hz", "f_measured_hz", "converged"]
                     + [f"{n}{s}" for n in names for s in ("", "_sigma", "_sigma_coloured")]
                     + [f"{n}{s}" for n in derivs for s in ("", "_sigma")] + ["warnings"])
        for w in windows:
            row = [w.start, w.end, w.mach, w.qbar, w.V, w.p, w.f_alpha_hz, w.f_measured_hz, w.converged]
            for n in names:
                row += list(w.parameters.get(n, (None, None, None)))
            for n in derivs:
                row += list(w.derivatives.get(n, (None, None)))
            out.writerow(["" if v is None else v for v in row] + ["; ".join(w.warnings)])


def write_plot(windows, path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = sorted({n for w in windows for n in w.parameters})[:8]
    cols = 2
    rows = (len(names) + 1 + cols - 1) // cols + 0
    fig, axes = plt.subplots(rows, cols, figsize=(11, 3.0 * rows), squeeze=False)
    flat = list(axes.ravel())
    for ax, n in zip(flat, names):
        for clean, style in ((True, dict(fmt="o", color="C0", label="no warning")),
                             (False, dict(fmt="o", color="C3", mfc="none", label="with a warning"))):
            sel = [w for w in windows if n in w.parameters and (not w.warnings) == clean]
            if sel:
                ax.errorbar([w.mach for w in sel], [w.parameters[n][0] for w in sel],
                            yerr=[w.parameters[n][1] or 0.0 for w in sel], capsize=2, **style)
        ax.set_xlabel("Mach")
        ax.set_ylabel(n)
        ax.grid(alpha=0.3)
    ax = flat[len(names)]
    centre = [0.5 * (w.start + w.end) for w in windows]
    ax.plot(centre, [w.f_alpha_hz for w in windows], "o-", label="f_alpha (fitted static moment)")
    ax.plot(centre, [w.f_measured_hz for w in windows], "s--", label="f_measured (the rates)")
    ax.set_xlabel("flight time (s)")
    ax.set_ylabel("frequency (Hz)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    flat[0].legend(fontsize=8)
    for ax in flat[len(names) + 1:]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def report(windows) -> str:
    names = [n for n in ("Cma", "Cza", "Cmq") if any(n in w.parameters for w in windows)]
    head = f"{'start':>7}{'end':>8}{'Mach':>6}{'qbar kPa':>9}" + "".join(f"{n:>18}" for n in names) \
        + f"{'f_alpha':>9}{'f_meas':>8}  warnings"
    lines = [head]
    for w in windows:
        cells = "".join(f"{w.parameters[n][0]:>10.4g} ±{(w.parameters[n][1] or 0):<6.2g}" if n in w.parameters
                        else f"{'-':>18}" for n in names)
        fa = "-" if w.f_alpha_hz is None else f"{w.f_alpha_hz:.3g}"
        fm = "-" if w.f_measured_hz is None else f"{w.f_measured_hz:.3g}"
        lines.append(f"{w.start:>7.2f}{w.end:>8.2f}{w.mach:>6.2f}{w.qbar / 1e3:>9.2f}{cells}{fa:>9}{fm:>8}  "
                     + ("; ".join(w.warnings) if w.warnings else "-"))
    lines.append(summary_line(windows))
    return "\n".join(lines)


def summary(windows) -> dict:
    agree = [w for w in windows if w.f_alpha_hz is not None and w.f_measured_hz is not None
             and abs(w.f_alpha_hz / w.f_measured_hz - 1) <= 0.05]
    return {"windows": len(windows), "without_warning": sum(not w.warnings for w in windows),
            "converged": sum(w.converged for w in windows), "f_alpha_within_5_percent": len(agree),
            "seconds": sum(w.seconds for w in windows)}


def summary_line(windows) -> str:
    s = summary(windows)
    return (f"{s['windows']} windows: {s['without_warning']} without a warning, {s['converged']} converged; "
            f"f_alpha within 5 % of the measured frequency in {s['f_alpha_within_5_percent']}")


def run(args) -> int:
    rec, s, data = load(args)
    t0 = time.perf_counter()
    windows = run_history(s.model, s.params, data, args.window, args.step, args.workers, args.method,
                          args.process_noise, args.cycles)
    wall = time.perf_counter() - t0
    if args.csv:
        write_csv(windows, args.csv)
    if args.plot:
        write_plot(windows, args.plot, f"{os.path.basename(args.recording)}: {s.model}, {args.window:g} s windows"
                   + (f" (at least {args.cycles:g} cycles)" if args.cycles else ""))
    if args.rrd:
        from ..history_rerun import write_history
        write_history(windows, args.rrd)
    if args.json:
        print(json.dumps({"windows": [w.to_dict() for w in windows], "summary": {**summary(windows), "wall_seconds": wall},
                          "model": str(s.model), "method": args.method,
                          "process_noise": list(args.process_noise) if args.method == "filter-error" else []}))
    else:
        print(report(windows))
        print(f"{wall:.1f} s wall time on {args.workers} worker(s), {args.method}", file=sys.stderr)
    return 0
