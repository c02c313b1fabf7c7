"""``spinfit batch report``: a batch's results as a table and a plot.

A sweep (``batch simulate``): for every point of the sweep, scheme and method, each
coefficient's error against the truth over the seeds (mean and RMS), the mean sigma the
fits reported, and the flight's Cramer-Rao bound (:mod:`.schemes`), in percent of the true
value (in the coefficient's unit where the truth is zero); the plot draws the RMS error
against the first swept value with the bound beside it.  A fleet (``batch fit``,
``diagnose``, ``history``): one line per recording or window with its Mach number and
coefficients; the plot draws the coefficients against Mach over every flight.  Tasks that
failed are listed with their error either way.
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict

import numpy as np

from ..result_model import finite
from .rows import parameter_names
from .schemes import aerodynamic
from .store import identity_of, read_results

FIRST = ("Cma", "Cza", "Cmq", "Cm0", "Cn0")
"""The coefficients shown first, in this order."""


def coefficient_names(columns, wanted, need=("_sigma",)) -> list[str]:
    """The coefficients to show: ``wanted``, or those of :data:`FIRST` fitted (else the first four fitted)."""
    fitted = aerodynamic(parameter_names(columns))
    fitted = [n for n in fitted if all(f"{n}{s}" in columns for s in need)]
    if wanted:
        missing = [n for n in wanted if n not in fitted]
        if missing:
            from .errors import BatchError
            raise BatchError(f"--coefficients: {', '.join(missing)} not among the fitted "
                             f"({', '.join(fitted) or 'none'})")
        return list(wanted)
    first = [n for n in FIRST if n in fitted]
    return first or fitted[:4]


def _values(rows, name):
    return np.array([np.nan if r.get(name) is None else r[name] for r in rows], dtype=float)


def _rms(x) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def _mean(x) -> float:
    x = x[np.isfinite(x)]
    return float(np.mean(x)) if x.size else math.nan


def sweep_groups(rows: list[dict], swept: list[str], names: list[str]) -> list[dict]:
    """Per point, scheme and method: the fits, and per coefficient the error statistics."""
    groups = defaultdict(list)
    for r in rows:
        if r.get("error") is None:
            key = tuple(r.get(f"swept_{n}") for n in swept) + (r.get("scheme"), r.get("method"))
            groups[key].append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple((v is None, v if v is not None else 0) for v in k)):
        g = groups[key]
        entry = {"swept": dict(zip(swept, key[:len(swept)])), "scheme": key[-2], "method": key[-1],
                 "fits": len(g), "converged": sum(bool(r.get("converged")) for r in g), "coefficients": {}}
        for n in names:
            truth = _values(g, f"{n}_true")
            t = _mean(truth)
            scale = 100.0 / abs(t) if t and math.isfinite(t) else 1.0
            err = _values(g, f"{n}_error")
            entry["coefficients"][n] = {
                "truth": t, "unit": "%" if scale != 1.0 else "abs",
                "mean_error": _mean(err) * scale, "rms_error": _rms(err) * scale,
                "mean_sigma": _mean(_values(g, f"{n}_sigma")) * scale,
                "bound": _mean(_values(g, f"{n}_crb")) * scale}
            c = entry["coefficients"][n]
            c["rms_over_bound"] = c["rms_error"] / c["bound"] if c["bound"] > 0 else math.nan
        out.append(entry)
    return out


def _cell(v, fmt=".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def sweep_table(groups, swept, names, identity) -> str:
    lines = [f"sweep of {', '.join(swept) or 'nothing (one point)'}: schemes {', '.join(identity['schemes'])}, "
             f"methods {', '.join(identity['methods'])}{', noisy variant' if identity.get('noisy') else ''}"]
    for n in names:
        unit = groups[0]["coefficients"][n]["unit"] if groups else "%"
        lines += ["", f"{n}: error against the truth over the seeds, the mean reported sigma and the flight's "
                      f"Cramer-Rao bound ({'percent of the true value' if unit == '%' else 'absolute'})",
                  "".join(f"{s:>10}" for s in swept) + f"  {'scheme':<11}{'method':<14}{'fits':>5}"
                  f"{'mean err':>10}{'rms err':>10}{'sigma':>9}{'bound':>9}{'rms/bound':>10}"]
        for g in groups:
            c = g["coefficients"][n]
            lines.append("".join(f"{_cell(g['swept'][s], 'g'):>10}" for s in swept)
                         + f"  {g['scheme']:<11}{g['method']:<14}{g['fits']:>5}{_cell(c['mean_error'], '+.3f'):>10}"
                           f"{_cell(c['rms_error'], '.3f'):>10}{_cell(c['mean_sigma'], '.3f'):>9}"
                           f"{_cell(c['bound'], '.3f'):>9}{_cell(c['rms_over_bound'], '.2f'):>10}")
    return "\n".join(lines)


def sweep_plot(groups, swept, names, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x_name, others = swept[0], swept[1:]
    cols = min(2, len(names))
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.6 * rows), squeeze=False)
    lines = defaultdict(list)
    for g in groups:
        label = ", ".join([g["scheme"], g["method"]] + [f"{s}={g['swept'][s]:g}" for s in others])
        lines[label].append(g)
    for ax, n in zip(axes.ravel(), names):
        unit = groups[0]["coefficients"][n]["unit"]
        bound_drawn = False
        for i, (label, gs) in enumerate(lines.items()):
            gs = sorted(gs, key=lambda g: g["swept"][x_name])
            x = [g["swept"][x_name] for g in gs]
            ax.plot(x, [g["coefficients"][n]["rms_error"] for g in gs], "o-", color=f"C{i}", label=f"{label}: rms error")
            if not bound_drawn:
                ax.plot(x, [g["coefficients"][n]["bound"] for g in gs], "k--", label="Cramer-Rao bound")
                bound_drawn = True
        ax.set_xlabel(x_name)
        ax.set_ylabel(f"{n} error ({'% of truth' if unit == '%' else 'abs'})")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fleet_table(rows, names, identity) -> str:
    windows = identity["command"] == "history"
    head = f"{'recording':<28}" + (f"{'start':>7}{'end':>7}" if windows else "") + f"{'Mach':>6}" \
        + "".join(f"{n:>20}" for n in names) + "  " + ("verdict" if identity["command"] == "diagnose" else "warnings")
    lines = [f"batch {identity['command']}: {len({r['task'] for r in rows})} recordings", "", head]
    for r in rows:
        if r.get("error") is not None:
            continue
        name = os.path.basename(r["recording"])
        cells = "".join(f"{_cell(r.get(n), '.4g'):>11} ±{_cell(r.get(f'{n}_sigma'), '.2g'):<7}" for n in names)
        span = f"{_cell(r.get('start'), '.2f'):>7}{_cell(r.get('end'), '.2f'):>7}" if windows else ""
        tail = r.get("verdict") if identity["command"] == "diagnose" else (r.get("warnings") or "-")
        lines.append(f"{name[:27]:<28}{span}{_cell(r.get('mach'), '.2f'):>6}{cells}  {tail}")
    return "\n".join(lines)


def fleet_plot(rows, names, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = names[:6]
    cols = min(2, len(names))
    nrows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(6.0 * cols, 3.4 * nrows), squeeze=False)
    flights = defaultdict(list)
    for r in rows:
        if r.get("error") is None:
            flights[os.path.basename(r["recording"])].append(r)
    for ax, n in zip(axes.ravel(), names):
        for i, (flight, rs) in enumerate(sorted(flights.items())):
            rs = [r for r in rs if r.get(n) is not None and r.get("mach") is not None]
            ax.errorbar([r["mach"] for r in rs], [r[n] for r in rs], yerr=[r.get(f"{n}_sigma") or 0.0 for r in rs],
                        fmt="o", capsize=2, color=f"C{i % 10}", label=flight if len(flights) <= 12 else None)
        ax.set_xlabel("Mach")
        ax.set_ylabel(n)
        ax.grid(alpha=0.3)
    if len(flights) <= 12:
        axes.ravel()[0].legend(fontsize=7)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def failures(rows) -> list[str]:
    """One line per failed task or fit."""
    out = []
    for r in rows:
        if r.get("error") is not None:
            what = r.get("recording") or r["task"]
            if r.get("scheme"):
                what += f" ({r['scheme']}, {r.get('method')})"
            out.append(f"failed: {what}: {r['error']}")
    return out


def report(path, *, plot=None, coefficients=(), as_json: bool = False) -> int:
    """Print the table of the results at ``path`` (and write the plot); 0, or 3 when tasks failed."""
    table = read_results(path)
    identity = identity_of(table)
    rows = table.to_pylist()
    columns = table.column_names
    if identity["command"] == "simulate":
        swept = list(identity["swept"])
        names = coefficient_names(columns, coefficients, need=("_sigma", "_error"))
        groups = sweep_groups(rows, swept, names)
        if as_json:
            print(json.dumps(finite({"command": "simulate", "swept": swept, "groups": groups,
                                     "failed": failures(rows)})))
        else:
            print(sweep_table(groups, swept, names, identity))
        if plot and groups and swept:
            sweep_plot(groups, swept, names, plot)
    else:
        names = coefficient_names(columns, coefficients)
        if as_json:
            keep = ["recording", "start", "end", "mach", "converged", "warnings", "verdict"]
            print(json.dumps(finite({"command": identity["command"],
                                     "rows": [{k: r.get(k) for k in keep + [x for n in names for x in (n, f"{n}_sigma")]}
                                              for r in rows if r.get("error") is None], "failed": failures(rows)})))
        else:
            print(fleet_table(rows, names, identity))
        if plot:
            fleet_plot(rows, names, plot)
    if not as_json:
        for line in failures(rows):
            print(line)
    return 3 if failures(rows) else 0


__all__ = ["report", "sweep_groups", "sweep_table", "fleet_table", "coefficient_names", "failures"]
