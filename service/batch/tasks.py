"""What a Dask worker computes: one task is one recording or one simulated flight.

A task is a small frozen object (picklable: options, a path or the recording's bytes, a
scenario's JSON object); :func:`perform` runs it on a worker and returns its rows
(:mod:`.rows`).  Whatever goes wrong inside becomes the task's one error row, never an
exception that would lose the batch.
"""

from __future__ import annotations

import io
import os
import time
from dataclasses import dataclass, field

from estimator import FlightData, Scenario, Vehicle, WindowFitter, auto, diagnose, fit
from estimator.errors import DataError, SpinfitError
from estimator.fitting.filter_error import PROCESS_NOISE_KINDS
from estimator.windows.along import coast_windows, summarise
from replay import read_recording

from ..options import setup
from .rows import fit_columns, number, truth_columns, window_columns
from .schemes import cramer_rao, scheme_model, scheme_parameters, scheme_weights, truth


@dataclass(frozen=True)
class ModelOptions:
    """The model and span options of ``spinfit fit``, applied to each recording on its worker
    (a recording's own instrument values are read there)."""

    effects: str = ""
    fix: tuple = ()
    free: tuple = ()
    guess: tuple = ()
    start: float | None = None
    end: float | None = None
    vehicle: Vehicle | None = None
    weights: dict | None = None
    method: str = "output-error"
    process_noise: tuple = PROCESS_NOISE_KINDS

    def identity(self) -> dict:
        """What decides the results (a resumed batch must have the same); the process noise only
        with the filter-error method, which estimates it."""
        return {"effects": self.effects, "fix": list(self.fix), "free": list(self.free), "guess": list(self.guess),
                "start": self.start, "end": self.end, "weights": self.weights, "method": self.method,
                "process_noise": list(self.process_noise) if self.method == "filter-error" else [],
                "vehicle": None if self.vehicle is None else self.vehicle.as_dict()}


@dataclass(frozen=True)
class RecordingTask:
    """One recording: fitted whole (``kind="fit"``), diagnosed (``"diagnose"``), or window by window
    (``"history"``).

    Attributes
    ----------
    key : str
        The recording's absolute path (what a resumed batch recognises).
    recording : str
        Its path as given.
    kind : str
    options : ModelOptions
    run : str
        The invocation's id.
    content : bytes or None
        The file's bytes, read where the batch was started (``--send``); None: the worker
        reads ``key``.
    window, step : float or None
        The history's windows (s).
    cycles : float or None
        The fewest cycles of the measured oscillation a history window holds
        (:func:`estimator.windows.along.coast_windows`).
    auto : bool
        Diagnose with ``--auto`` (add effects until the model is adequate).
    max_steps, max_refits : int or None
        As ``spinfit diagnose`` takes them.
    unreadable : str or None
        Why the file could not be read where the batch was started (with ``--send``).
    """

    key: str
    recording: str
    kind: str
    options: ModelOptions
    run: str
    content: bytes | None = field(default=None, repr=False)
    window: float | None = None
    step: float | None = None
    cycles: float | None = None
    auto: bool = False
    max_steps: int = 6
    max_refits: int | None = None
    unreadable: str | None = None

    def columns(self) -> dict:
        return {"task": self.key, "kind": self.kind, "recording": self.recording}

    def compute(self) -> list[dict]:
        if self.unreadable is not None:
            raise OSError(self.unreadable)
        rec = read_recording(self.key if self.content is None else io.BytesIO(self.content))
        o = self.options
        s = setup(o.effects, o.fix, o.free, o.guess, rec.instruments())
        data = rec.flight_data(o.vehicle, o.start, o.end)
        read = {"read_report": "; ".join(rec.report.lines())}
        if self.kind == "fit":
            result = fit(s.model, data, s.params, weights=o.weights, method=o.method, process_noise=o.process_noise)
            return [{**read, **_fit_row(result, data)}]
        if self.kind == "diagnose":
            return [{**read, **self._diagnosis_row(s, data)}]
        return [{**read, **row} for row in self._windows(s, data)]

    def _diagnosis_row(self, s, data) -> dict:
        if self.auto:
            steps = auto(s.model, data, s.params, max_steps=self.max_steps, max_refits=self.max_refits,
                         method=self.options.method, process_noise=self.options.process_noise)
            d = steps[-1].diagnosis
            added = [st.added for st in steps if st.added]
            stopped = steps[-1].stopped
        else:
            d = diagnose(s.model, data, s.params, max_refits=self.max_refits, method=self.options.method,
                         process_noise=self.options.process_noise)
            added, stopped = [], None
        best = d.best
        return {**_fit_row(d.result, data), "verdict": d.summary, "adequate": bool(d.adequate),
                "best_effect": None if best is None else best.effect,
                "best_delta_bic": None if best is None else number(best.delta_bic),
                "candidates": "; ".join(f"{c.effect} {c.delta_bic:+.1f}{' *' if c.significant else ''}"
                                        for c in d.candidates),
                "effects_added": ",".join(added), "stopped": stopped}

    def _windows(self, s, data) -> list[dict]:
        """Every window, each from the one before, as :func:`estimator.history` fits them (its loop,
        here with each window's fit at hand for the channels' RMS, which a ``HistoryWindow`` lacks)."""
        method = self.options.method
        fitter = WindowFitter(method=method, process_noise=self.options.process_noise)
        grid = list(coast_windows(data, self.window, self.step, self.cycles))
        if not grid:
            raise DataError(f"no window of {self.window:g} s fits in {data.t[0]:.3f} - {data.t[-1]:.3f} s")
        out = []
        for w in grid:
            t0 = time.perf_counter()
            try:
                fitted = fitter.fit(s.model, s.params, w)
            except (SpinfitError, ValueError, ArithmeticError) as exc:
                fitter = WindowFitter(method=method, process_noise=self.options.process_noise)      # the next window starts afresh
                out.append({"start": float(w.t[0]), "end": float(w.t[-1]), "converged": False,
                            "warnings": f"not fitted: {type(exc).__name__}: {exc}", "start_kind": "cold"})
                continue
            hw = summarise(fitted.result, w, fitted.start.value, time.perf_counter() - t0)
            out.append({**fit_columns(fitted.result), **window_columns(hw)})
        return out


def _fit_row(result, data) -> dict:
    return {**fit_columns(result), **window_columns(summarise(result, data, "cold", result.fit_seconds))}


@dataclass(frozen=True)
class FlightTask:
    """One simulated flight: the scenario at one point of the sweep, with one noise seed, fitted by
    every scheme (:mod:`.schemes`) and every method; one row per fit.

    Attributes
    ----------
    key : str
        ``seed=S NAME=VALUE ...`` (what a resumed batch recognises).
    scenario : dict
        The scenario file's object with the point's values in place.
    seed : int
    swept : tuple of (str, float)
        The point's values.
    noisy : bool
        The scenario's ``noisy_variant_sigma`` instead of ``noise_sigma``.
    schemes, methods : tuple of str
    run : str
    process_noise : tuple of str
        With the filter-error method: the kinds of process noise estimated.
    """

    key: str
    scenario: dict
    seed: int
    swept: tuple
    noisy: bool
    schemes: tuple
    methods: tuple
    run: str
    process_noise: tuple = PROCESS_NOISE_KINDS

    def columns(self) -> dict:
        return {"task": self.key, "kind": "simulate", "seed": self.seed,
                **{f"swept_{n}": float(v) for n, v in self.swept}}

    def compute(self) -> list[dict]:
        sc = Scenario.from_dict(self.scenario)
        sim = sc.run(seed=self.seed, noisy=self.noisy)
        data = FlightData(sim.t, sim.y, sim.V, sim.qbar, sim.p, sc.vehicle)
        true = truth(sc)
        bound = cramer_rao(sc, data, sc.noisy_variant if self.noisy else sc.noise)
        rows = []
        for scheme in self.schemes:
            model = scheme_model(sc, scheme)
            params = scheme_parameters(sc, model)
            for method in self.methods:
                t0 = time.perf_counter()
                try:
                    result = fit(model, data, params, weights=scheme_weights(sc, method), method=method,
                                 process_noise=self.process_noise)
                except (SpinfitError, ValueError, ArithmeticError) as exc:
                    rows.append({"scheme": scheme, "method": method, "converged": False,
                                 "error": f"{type(exc).__name__}: {exc}"})
                    continue
                rows.append({"scheme": scheme, **_fit_row(result, data), **truth_columns(result, true, bound),
                             "fit_seconds": time.perf_counter() - t0})
        return rows


def worker_name() -> str:
    """The Dask worker's address, or ``local`` outside a worker."""
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def perform(task) -> list[dict]:
    """Run ``task`` and return its rows, each with the task's columns, ``row``, ``run``, ``worker``,
    ``seconds`` and ``error``; a task that fails returns one row with its ``error``."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    t0 = time.perf_counter()
    try:
        rows = task.compute()
        error = None
    except Exception as exc:           # a task's failure is its row, whatever it was
        rows, error = [{}], f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    seconds = time.perf_counter() - t0
    common = {**task.columns(), "run": task.run, "worker": worker_name(), "seconds": seconds}
    return [{**common, "row": i, "error": error, **row} for i, row in enumerate(rows)]


def failed(task, error: str) -> list[dict]:
    """The error row of a task that never returned (its worker died, it could not be sent)."""
    return [{**task.columns(), "run": task.run, "worker": None, "seconds": None, "row": 0, "error": error}]


def versions() -> dict:
    """What a worker runs: spinfit's version and where it imports it from (checked before a batch)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        spinfit = version("spinfit")
    except PackageNotFoundError:
        spinfit = None
    import service
    return {"spinfit": spinfit, "path": os.path.dirname(os.path.dirname(os.path.abspath(service.__file__)))}


__all__ = ["ModelOptions", "RecordingTask", "FlightTask", "perform", "failed", "worker_name", "versions"]
