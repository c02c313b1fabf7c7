"""The columns of a batch's results: one row per recording, window or fit of a simulated flight.

Every row has ``task`` (what was computed: a recording's path, a simulated flight's seed and
swept values), ``kind`` (``fit``, ``diagnose``, ``history``, ``simulate``), ``row`` (its place
among the task's rows), ``run`` (the invocation that computed it), ``worker``, ``seconds``
(the task's wall time on its worker) and ``error`` (None, or why the task failed: such a row
has nothing else).  A fit adds, for each free parameter ``X``: ``X``, ``X_sigma`` (Cramer-Rao)
and ``X_sigma_coloured``; per channel ``c``: ``rms_c`` and ``noise_c`` (the noise the fit
weighted it with); ``converged``, ``method``, ``model``, ``samples``, ``fit_seconds``; the
window's ``start``, ``end``, ``mach``, ``qbar``, ``V``, ``p``, ``f_alpha_hz``,
``f_measured_hz``, the derivatives (``M_alpha``, ``M_alpha_sigma``, ...), ``warnings`` and
``notes`` (each joined by ``"; "``).
"""

from __future__ import annotations

import math

from estimator import FitResult, HistoryWindow
from estimator.data import CHANNELS


def number(x) -> float | None:
    """A finite float, or None (Parquet's null) for None and non-finite values."""
    return float(x) if x is not None and math.isfinite(x) else None


def fit_columns(result: FitResult) -> dict:
    """A fit's parameters, channels and convergence."""
    out: dict = {}
    for name in result.free_names:
        out[name] = number(result.value(name))
        out[f"{name}_sigma"] = number(result.sigma(name))
        out[f"{name}_sigma_coloured"] = number(result.sigma_coloured(name))
    for c in CHANNELS:
        out[f"rms_{c}"] = number(result.channels[c].rms)
        out[f"noise_{c}"] = number(result.channels[c].sigma)
    out.update(converged=bool(result.converged), method=result.method, model=str(result.model),
               samples=int(result.samples), fit_seconds=number(result.fit_seconds))
    return out


def window_columns(window: HistoryWindow) -> dict:
    """A window's conditions, derivatives, frequencies and what is wrong with it."""
    out = {"start": window.start, "end": window.end, "mach": number(window.mach), "qbar": number(window.qbar),
           "V": number(window.V), "p": number(window.p), "f_alpha_hz": number(window.f_alpha_hz),
           "f_measured_hz": number(window.f_measured_hz), "converged": bool(window.converged),
           "start_kind": window.start_kind}
    for name, (value, sigma) in window.derivatives.items():
        out[name] = number(value)
        out[f"{name}_sigma"] = number(sigma)
    out["warnings"] = "; ".join(window.warnings)
    out["notes"] = "; ".join(window.notes)
    return out


def window_parameter_columns(window: HistoryWindow) -> dict:
    """A window's parameters (``X``, ``X_sigma``, ``X_sigma_coloured``) where its fit is not at hand."""
    out = {}
    for name, (value, sigma, coloured) in window.parameters.items():
        out[name] = number(value)
        out[f"{name}_sigma"] = number(sigma)
        out[f"{name}_sigma_coloured"] = number(coloured)
    return out


def truth_columns(result: FitResult, true: dict, bound: dict | None) -> dict:
    """For each free parameter with a true value: ``X_true``, ``X_error`` (fitted minus true),
    ``X_error_percent`` (where the truth is not zero) and ``X_crb`` (the flight's Cramer-Rao bound)."""
    out = {}
    for name in result.free_names:
        if name not in true:
            continue
        t = true[name]
        err = result.value(name) - t
        out[f"{name}_true"] = number(t)
        out[f"{name}_error"] = number(err)
        out[f"{name}_error_percent"] = number(100.0 * err / abs(t)) if t else None
        out[f"{name}_crb"] = number(bound.get(name)) if bound else None
    return out


def parameter_names(columns) -> list[str]:
    """The fitted parameters among a table's columns: those with an ``X_sigma`` beside ``X``."""
    cols = set(columns)
    return [c for c in columns if f"{c}_sigma" in cols and f"{c}_sigma_coloured" in cols]


__all__ = ["fit_columns", "window_columns", "window_parameter_columns", "truth_columns", "number",
           "parameter_names"]
