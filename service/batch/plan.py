"""A batch's tasks and its identity (what a resumed run must share), from the user's options."""

from __future__ import annotations

import hashlib
import json
import os

from estimator import Scenario
from estimator.errors import DataError, ParameterError
from estimator.fitting.filter_error import PROCESS_NOISE_KINDS

from .sweep import Axis, applied, points
from .tasks import FlightTask, ModelOptions, RecordingTask


def recording_tasks(paths, kind: str, options: ModelOptions, run: str, *, send: bool = False,
                    window: float | None = None, step: float | None = None, cycles: float | None = None,
                    auto: bool = False,
                    max_steps: int = 6, max_refits: int | None = None) -> list[RecordingTask]:
    """One task per recording (a path given twice is one task)."""
    out, seen = [], set()
    for path in paths:
        key = os.path.abspath(path)
        if key in seen:
            continue
        seen.add(key)
        content, unreadable = None, None
        if send:
            try:
                with open(key, "rb") as f:
                    content = f.read()
            except OSError as exc:
                unreadable = f"cannot read {path} here to send it: {exc.strerror or exc}"
        out.append(RecordingTask(key, path, kind, options, run, content=content, window=window, step=step,
                                 cycles=cycles, auto=auto, max_steps=max_steps, max_refits=max_refits, unreadable=unreadable))
    return out


def recording_identity(kind: str, options: ModelOptions, **more) -> dict:
    """The command and the options that decide a fleet's rows."""
    return {"command": kind, "options": options.identity(), **more}


def flight_key(seed: int, point) -> str:
    return " ".join([f"seed={seed}"] + [f"{n}={v!r}" for n, v in point])


def flight_tasks(scenario: dict, sweep: tuple[Axis, ...], seeds: int, noisy: bool, schemes: tuple,
                 methods: tuple, run: str, process_noise: tuple = PROCESS_NOISE_KINDS) -> list[FlightTask]:
    """Every seed at every point of the sweep (the seeds outermost: an interrupted sweep has
    covered every point alike); each point's scenario checked here, in one line."""
    grid = points(sweep)
    scenarios = []
    for point in grid:
        d = applied(scenario, sweep, point)
        try:
            sc = Scenario.from_dict(d)
        except DataError as exc:
            where = ", ".join(f"{n}={v:g}" for n, v in point) or "the scenario"
            raise ParameterError(f"{where}: {exc}") from None
        if noisy and sc.noisy_variant is None:
            raise ParameterError("--noisy: the scenario has no noisy_variant_sigma")
        scenarios.append(d)
    return [FlightTask(flight_key(seed, point), d, seed, point, noisy, schemes, methods, run, process_noise)
            for seed in range(seeds) for point, d in zip(grid, scenarios)]


def flight_identity(scenario: dict, sweep: tuple[Axis, ...], noisy: bool, schemes: tuple, methods: tuple,
                    process_noise: tuple = PROCESS_NOISE_KINDS) -> dict:
    """What decides a sweep's rows: the scenario's contents, what is swept (not its values: more of
    them only add tasks), the noise variant, the schemes, the methods and, with the filter-error
    method, the process noise it estimates."""
    digest = hashlib.sha256(json.dumps(scenario, sort_keys=True).encode()).hexdigest()[:16]
    return {"command": "simulate", "scenario_sha256": digest, "swept": [a.name for a in sweep], "noisy": noisy,
            "schemes": list(schemes), "methods": list(methods),
            "process_noise": list(process_noise) if "filter-error" in methods else []}


__all__ = ["recording_tasks", "recording_identity", "flight_tasks", "flight_identity", "flight_key"]
