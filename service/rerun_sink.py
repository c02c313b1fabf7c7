"""The Rerun stream of a run: measurements against the model, coefficient histories, fit statistics.

One explicit :class:`rerun.RecordingStream` per run.  Entity paths read like
the physics; telemetry time (s) is the ``telemetry_time`` timeline:

- ``channels/<q|r|ay|az>/measured``, ``.../model``, ``.../residual``: per
  window, the samples not yet logged by the previous window, in one
  chunk each (all series of a send go out in one ``send_chunks`` call);
  the measurement as dots (``SeriesPoints``), which Rerun draws over the
  model's line;
- ``coefficients/<name>/value``, ``.../upper``, ``.../lower``: every free
  parameter (initial states aside) and its one-sigma band, at the window's
  middle;
- ``flight/V``, ``flight/qbar``, ``flight/p``: the window means;
- ``fit/rms/<channel>``, ``fit/fit_percent/<channel>``, ``fit/seconds``,
  ``fit/jacobians``, ``fit/converged``, ``fit/skipped``: the window fit statistics;
- ``fit/rms_over_floor``: six series (:data:`OVER_FLOOR_SERIES`), each
  channel's residual RMS over the noise floor, estimated from the
  measurements of the windows sent together (:func:`batch_floor`: a send of
  many overlapping windows counts each sample once), and two reference
  lines, the floor (1) and the limit above which a window is above it
  (:func:`service.misfit.excess_limit`); one entity, so one chunk a send;
- ``above_floor``: each window's state, ``at the floor`` or ``q r above the
  floor`` (``StateChange``, at the window's middle);
- ``log``: model changes and warnings (``TextLog``).

The default blueprint (:func:`blueprint`) gives each channel a row: its
measurement over its model, and its residual; every channel has one colour
(:data:`CHANNEL_COLORS`) in every view, and no view mixes units.

Targets: ``off``, ``save:PATH.rrd``, ``connect[:URL]`` (a viewer the user
started), ``spawn`` (starts a viewer; without a display it is not tried, and
when it fails the sink warns and turns itself off).
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
import uuid
from collections import deque
from typing import Callable, Iterable
from urllib.parse import urlsplit

import numpy as np

from estimator.data import CHANNEL_UNITS, CHANNELS
from estimator.errors import SpinfitError
from estimator.fitting.noise import noise_floor, residual_floor
from estimator.model.rigid_body import STATE_NAMES

from .misfit import excess_limit, floor_precision

TIMELINE = "telemetry_time"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
CHANNEL_COLORS = {"q": (31, 119, 180), "r": (255, 127, 14), "ay": (44, 160, 44), "az": (148, 103, 189)}
"""One colour per channel, the same in every view: its model, residual and statistics."""
COLORS = {"measured": (100, 100, 100), "at_floor": (215, 215, 215), "above": (200, 80, 80),
          "value": (40, 120, 255), "band": (150, 190, 255)}
"""Grey enough for the dots to show on the light and the dark theme alike."""
MEASURED_SIZE = 1.0
"""Radius of the measurement's dots (UI points), drawn over the model's line ..."""
MODEL_WIDTH = 4.0
"""... which is wider, so that it shows around them where they agree."""
OVER_FLOOR_SERIES = (*CHANNELS, "floor", "limit")
"""The series of ``fit/rms_over_floor``: the channels, then 1 and :func:`service.misfit.excess_limit`."""
OVER_FLOOR_STYLE = {**{c: (c, CHANNEL_COLORS[c], 2.0) for c in CHANNELS},
                    "floor": ("noise floor", (150, 150, 150), 1.0),
                    "limit": ("above the floor beyond", COLORS["above"], 1.0)}
"""Name, colour and width of each series (the limit in the colour of the windows above the floor)."""
AT_FLOOR = "at the floor"
GAP_SAMPLES = 10
"""Sample intervals without a sample after which the model's and residual's lines break (windows
skipped); a frame or two lost does not break them."""


def window_state(above) -> str:
    """A window's state in ``above_floor``: ``at the floor``, or the channels whose residual RMS over
    the noise floor is above :func:`service.misfit.excess_limit` (``q r above the floor``)."""
    high = [c for c, up in zip(CHANNELS, above) if up]
    return f"{' '.join(high)} above the floor" if high else AT_FLOOR


STATES = tuple(window_state([(i >> b) & 1 for b in range(len(CHANNELS))]) for i in range(2 ** len(CHANNELS)))
"""Every state a window can have, at the floor first."""
FLIGHT = {"V": ("V", "m/s"), "qbar": ("dynamic pressure qbar", "Pa"), "p": ("spin rate p", "rad/s")}


class RerunTargetError(SpinfitError, ValueError):
    """A ``--rerun`` value that is not one of the forms understood."""


FLUSH_SECONDS = 0.25
"""Wall seconds between sends to the stream: a send costs far more than the values it
carries, and takes the interpreter from the fits (the sink's CPU at 0.1 s and at 0.25 s:
benchmarks/README.md, "Figures behind the constants"); a live view that moves four times a
second still follows the flight."""


class _Windows(list):
    """Queued window results ``(result, skipped)``, logged by :meth:`RerunSink._log_windows`."""

    def __init__(self, sink: "RerunSink", items):
        super().__init__(items)
        self.sink = sink

    def __call__(self) -> None:
        self.sink._log_windows(self)


def _batched(items):
    """Queue items in order, runs of consecutive windows merged into one."""
    out = []
    for what in items:
        if isinstance(what, _Windows) and out and isinstance(out[-1], _Windows):
            out[-1].extend(what)
        else:
            out.append(what)
    return out


def parse_target(text: str) -> tuple[str, str | None]:
    """``"save:out.rrd"`` -> ``("save", "out.rrd")``; also ``off``, ``spawn``, ``connect[:URL]``."""
    kind, sep, arg = (text or "off").partition(":")
    kind = kind.strip().lower()
    if kind in ("off", "spawn") and not sep:
        return kind, None
    if kind == "save" and arg:
        return kind, arg
    if kind == "connect":
        return kind, arg or None
    raise RerunTargetError(f"--rerun {text!r}: expected off, spawn, save:PATH.rrd or connect[:URL]")


def has_display() -> bool:
    """Whether a viewer window could open here."""
    if sys.platform != "linux":
        return True
    return any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def blueprint(coefficients: Iterable[str] = ()):
    """The default layout: per channel a row, the measurement (dots) over the model (a line in the
    channel's colour) and the residual in the channel's unit; beside them each window's residual
    RMS over the noise floor, the windows above the floor, the coefficients, the fit statistics and
    flight conditions (one unit per view) and the log."""
    import rerun.blueprint as rrb

    rows = []
    for i, c in enumerate(CHANNELS):
        unit = CHANNEL_UNITS[c]
        rows.append(rrb.Horizontal(
            rrb.TimeSeriesView(name=f"{c} ({unit}): measured (dots) and model", origin=f"channels/{c}",
                               contents=[f"+ channels/{c}/measured", f"+ channels/{c}/model"],
                               plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=i == 0)),
            rrb.TimeSeriesView(name=f"{c} residual ({unit})", origin=f"channels/{c}",
                               contents=[f"+ channels/{c}/residual"], plot_legend=rrb.PlotLegend(visible=False)),
            column_shares=[3, 2]))
    hidden = rrb.PlotLegend(visible=False)
    coef_views = [rrb.TimeSeriesView(name=n, origin=f"coefficients/{n}", plot_legend=hidden)
                  for n in coefficients]

    def view(name, paths):
        return rrb.TimeSeriesView(name=name, origin="/", contents=[f"+ {p}" for p in paths], plot_legend=hidden)

    by_unit = {}
    for c in CHANNELS:
        by_unit.setdefault(CHANNEL_UNITS[c], []).append(c)
    stats = [view(f"residual rms ({unit}): {', '.join(cs)}", [f"fit/rms/{c}" for c in cs]) for unit, cs in by_unit.items()]
    stats += [view("fit %", [f"fit/fit_percent/{c}" for c in CHANNELS]),
              view("fit time (s)", ["fit/seconds"]), view("Jacobians per fit", ["fit/jacobians"]),
              view("converged (1) or not (0)", ["fit/converged"]), view("windows skipped", ["fit/skipped"])]
    flight = [view(f"{label} ({unit})", [f"flight/{key}"]) for key, (label, unit) in FLIGHT.items()]
    excess = view("residual rms / noise floor, per window",
                  ["fit/rms_over_floor"])
    lanes = rrb.StateTimelineView(name="windows above the noise floor", origin="/", contents=["+ above_floor"])
    log = rrb.TextLogView(name="model changes and warnings", origin="log", columns=rrb.TextLogColumns(
        text_log_columns=[rrb.encodings.TextLogColumn(rrb.encodings.TextLogColumnKind.EntityPath, visible=False),
                          rrb.encodings.TextLogColumn(rrb.encodings.TextLogColumnKind.LogLevel),
                          rrb.encodings.TextLogColumn(rrb.encodings.TextLogColumnKind.Body)]))
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Vertical(*rows, name="measured, model and residual"),
                rrb.Vertical(
                    excess, lanes,
                    rrb.Tabs(*coef_views, name="coefficients"),
                    rrb.Tabs(*stats, name="fit statistics"),
                    rrb.Tabs(*flight, name="flight conditions"), row_shares=[2.2, 1, 2, 1.6, 1.2]),
                column_shares=[5, 2]),
            log, row_shares=[6, 1]),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        collapse_panels=True,
    )


class RerunSink:
    """Logs window results to one Rerun recording stream, from a thread of its own.

    Callers (the worker thread, the API's threads) only queue what is to be
    logged; a slow or vanished viewer never holds up a fit.  When more than
    ``max_queued`` items wait, the oldest are dropped and counted.

    Parameters
    ----------
    target : str
        ``off``, ``spawn``, ``save:PATH.rrd`` or ``connect[:URL]``.
    coefficients : iterable of str
        Coefficients that get a view of their own in the blueprint.
    application_id : str
    on_event : callable(level, message), optional
        Told when the sink falls back to off.
    """

    def __init__(self, target: str = "off", *, coefficients: Iterable[str] = (),
                 application_id: str = "spinfit", recording_id: str | None = None,
                 on_event: Callable[[str, str], None] | None = None, max_queued: int = 256):
        self.kind, self.arg = parse_target(target)
        self.on_event = on_event
        self.rec = None
        self.error: str | None = None
        self.windows = 0
        self.dropped = 0
        self._queue: deque = deque()
        self._max_queued = max_queued
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._logged_until = -np.inf
        self._interval: float | None = None
        self._styled: set[str] = set()
        if self.kind == "off":
            return
        import rerun as rr

        self._rr = rr
        bp = blueprint(coefficients)
        rec = rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()))
        if self.kind == "save":
            try:
                rec.save(self.arg, default_blueprint=bp)
            except RuntimeError as exc:                    # rerun reports an unwritable path this way
                raise RerunTargetError(f"--rerun save:{self.arg}: {exc}") from None
        elif self.kind == "connect":
            url = self.arg or DEFAULT_URL
            if not viewer_listening(url):
                self._fall_back(f"--rerun connect: no Rerun viewer is listening at {url} (start one with "
                                "`rerun`, or use --rerun save:PATH.rrd); Rerun is off")
                return
            rec.connect_grpc(url, default_blueprint=bp)
        else:
            if not has_display():
                self._fall_back("--rerun spawn: no display here (DISPLAY/WAYLAND_DISPLAY unset), so no viewer "
                                "can open; Rerun is off (use --rerun save:PATH.rrd and open the file elsewhere)")
                return
            try:
                rec.spawn(default_blueprint=bp)
                rec.flush(timeout_sec=5.0)
            except Exception as exc:
                self._fall_back(f"--rerun spawn failed ({exc}); Rerun is off")
                _disconnect_later(rec)
                return
        self.rec = rec
        self._static_styles()
        self._thread = threading.Thread(target=self._run, name="rerun sink", daemon=True)
        self._thread.start()

    @property
    def active(self) -> bool:
        return self.rec is not None

    @property
    def path(self) -> str | None:
        return self.arg if self.kind == "save" else None

    def _fall_back(self, message: str) -> None:
        self.error = message
        rec, self.rec = self.rec, None
        if rec is not None:
            _disconnect_later(rec)
        if self.on_event is not None:
            self.on_event("warning", message)

    def _put(self, what: Callable[[], None]) -> None:
        with self._cond:
            if self.rec is None or self._thread is None:
                return
            if len(self._queue) >= self._max_queued:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(what)
            if len(self._queue) == 1:    # the sink waits for a first item; then for FLUSH_SECONDS, timed
                self._cond.notify()

    def _run(self) -> None:
        last = -np.inf
        while True:
            with self._cond:
                while not self._queue:
                    self._cond.wait()
                # at most one send per FLUSH_SECONDS: the windows that arrive meanwhile go out together
                while None not in self._queue and time.monotonic() - last < FLUSH_SECONDS:
                    self._cond.wait(FLUSH_SECONDS - (time.monotonic() - last))
                items = list(self._queue)
                self._queue.clear()
            last = time.monotonic()
            for what in _batched(items):
                if what is None:
                    return
                if self.rec is None:
                    continue
                try:
                    what()
                except Exception as exc:   # a viewer gone or a sink broken: the service goes on without it
                    self._fall_back(f"Rerun stream failed ({type(exc).__name__}: {exc}); Rerun is off")

    # -- styling ----------------------------------------------------------------
    def _static_styles(self) -> None:
        """Colours, widths and names, logged once: the same in every view of the entity."""
        rr = self._rr
        rec = self.rec
        for c in CHANNELS:
            color = CHANNEL_COLORS[c]
            rec.log(f"channels/{c}/measured", rr.SeriesPoints(colors=[COLORS["measured"]], names=f"{c} measured",
                                                              marker_sizes=[MEASURED_SIZE]), static=True)
            rec.log(f"channels/{c}/model", rr.SeriesLines(colors=[color], names=f"{c} model", widths=[MODEL_WIDTH]),
                    static=True)
            rec.log(f"channels/{c}/residual", rr.SeriesLines(colors=[color], names=f"{c} residual", widths=[1.0]),
                    static=True)
            for kind in ("rms", "fit_percent"):
                rec.log(f"fit/{kind}/{c}", rr.SeriesLines(colors=[color], names=c, widths=[2.0]), static=True)
        rec.log("above_floor", rr.StateConfiguration(
            values=list(STATES), colors=[COLORS["at_floor"]] + [COLORS["above"]] * (len(STATES) - 1)), static=True)
        names, colors, widths = zip(*(OVER_FLOOR_STYLE[k] for k in OVER_FLOOR_SERIES))
        rec.log("fit/rms_over_floor", rr.SeriesLines(colors=list(colors), names=list(names), widths=list(widths)),
                static=True)
        rec.log("log", rr.TextLog("Rerun stream of a spinfit run", level=rr.TextLogLevel.INFO))

    def _style_coefficient(self, name: str) -> None:
        if name in self._styled:
            return
        rr = self._rr
        self._styled.add(name)
        self.rec.log(f"coefficients/{name}/value", rr.SeriesLines(colors=[COLORS["value"]], names=name, widths=[2.0]),
                     static=True)
        for side in ("upper", "lower"):
            self.rec.log(f"coefficients/{name}/{side}",
                         rr.SeriesLines(colors=[COLORS["band"]], names=f"{name} {'+' if side == 'upper' else '-'}1 sigma",
                                        widths=[0.75]), static=True)

    # -- logging ------------------------------------------------------------------
    def log_text(self, level: str, message: str) -> None:
        """A line in the ``log`` entity (model changes, warnings)."""
        rr = getattr(self, "_rr", None)
        if rr is None:
            return
        levels = {"info": rr.TextLogLevel.INFO, "warning": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR}

        def log():
            self.rec.set_time(TIMELINE, duration=max(self._logged_until, 0.0))
            self.rec.log("log", rr.TextLog(message, level=levels.get(level, rr.TextLogLevel.INFO)))
        self._put(log)

    def log_window(self, result, skipped: int = 0) -> None:
        """One window result (:class:`service.worker.WindowResult` with its fit)."""
        if result.fit is not None:
            self._put(_Windows(self, [(result, skipped)]))

    def _log_windows(self, batch) -> None:
        """Windows queued together: their new samples and their scalars, one call per series.

        A call costs far more than the values it carries, so when the worker
        runs ahead of the sink the windows waiting are sent as columns.
        """
        rr = self._rr
        chunks = []
        parts = []
        before = self._logged_until
        for result, _ in batch:
            fit = result.fit
            new = fit.t > self._logged_until + 1e-7
            if new.any():
                parts.append((fit.t[new], fit.y[new], fit.prediction[new], fit.residuals[new]))
                self._logged_until = float(fit.t[new][-1])
        if parts:
            t, y, model, residual = (np.concatenate(a) for a in zip(*parts))
            index = [rr.TimeColumn(TIMELINE, duration=_durations(t))]
            tb, at = self._breaks(before, t)
            broken = [rr.TimeColumn(TIMELINE, duration=_durations(tb))]
            for c, name in enumerate(CHANNELS):
                chunks.append(rr.chunk.Chunk.from_columns(f"channels/{name}/measured", index,
                                                          rr.Scalars.columns(scalars=y[:, c])))
                for kind, values in (("model", model[:, c]), ("residual", residual[:, c])):
                    chunks.append(rr.chunk.Chunk.from_columns(
                        f"channels/{name}/{kind}", broken, rr.Scalars.columns(scalars=np.insert(values, at, np.nan))))
        series: dict[str, tuple[list, list]] = {}
        states: dict[str, tuple[list, list]] = {}
        floor = batch_floor([result.fit for result, _ in batch])
        for result, skipped in batch:
            for name in self._scalars(result, skipped, floor, series, states):
                self._style_coefficient(name)
        for path, (times, values) in series.items():
            index = [rr.TimeColumn(TIMELINE, duration=_durations(times))]
            chunks.append(rr.chunk.Chunk.from_columns(path, index, rr.Scalars.columns(scalars=np.array(values))))
        for path, (times, values) in states.items():
            index = [rr.TimeColumn(TIMELINE, duration=_durations(times))]
            chunks.append(rr.chunk.Chunk.from_columns(path, index, rr.StateChange.columns(state=values)))
        rr.send_chunks(chunks, recording=self.rec)      # one call: each call hands the interpreter over
        self.windows += len(batch)

    def _breaks(self, before: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the model's and residual's lines break: after the last sample before a gap of more
        than :data:`GAP_SAMPLES` intervals (windows skipped), one NaN row, which Rerun draws as no
        line.  Returns the times with the NaN rows and where they go (for :func:`numpy.insert`)."""
        if self._interval is None and t.size > 1:
            self._interval = float(np.median(np.diff(t)))
        if self._interval is None:
            return t, np.zeros(0, dtype=int)
        times = np.concatenate(([before], t)) if np.isfinite(before) else t
        gap = np.flatnonzero(np.diff(times) > GAP_SAMPLES * self._interval)
        at = gap + 1 - (times.size - t.size)          # positions in t of the first sample after each gap
        return np.insert(t, at, times[gap] + self._interval), at

    @staticmethod
    def _scalars(result, skipped: int, floor: tuple[np.ndarray, int], series: dict, states: dict) -> list[str]:
        """Add a window's scalars to ``series`` and its above-the-floor states to ``states``
        (path -> times, values), against ``floor`` (:func:`batch_floor`); the coefficients logged."""
        t = 0.5 * (result.t_start + result.t_end)
        fit = result.fit

        def add(path, value, into=series, convert=float):
            times, values = into.setdefault(path, ([], []))
            times.append(t)
            values.append(convert(value))

        names = []
        for name, p in result.summary["parameters"].items():
            if not p["free"] or name in STATE_NAMES or p["value"] is None:
                continue
            names.append(name)
            add(f"coefficients/{name}/value", p["value"])
            if p["sigma"] is not None:
                add(f"coefficients/{name}/upper", p["value"] + p["sigma"])
                add(f"coefficients/{name}/lower", p["value"] - p["sigma"])
        for key in ("V", "qbar", "p"):
            add(f"flight/{key}", getattr(result, key))
        for name, ch in result.summary["channels"].items():
            if ch["rms"] is not None:
                add(f"fit/rms/{name}", ch["rms"])
            if ch["fit_percent"] is not None:
                add(f"fit/fit_percent/{name}", ch["fit_percent"])
        ratio, limit = window_excess(fit, *floor)
        add("fit/rms_over_floor", (*ratio, 1.0, limit), convert=lambda v: [float(x) for x in v])
        add("above_floor", window_state(ratio > limit), states, str)
        add("fit/seconds", fit.fit_seconds)
        add("fit/jacobians", fit.jacobians)
        add("fit/converged", 1.0 if fit.converged else 0.0)
        add("fit/skipped", skipped)
        return names

    def close(self, timeout: float = 10.0) -> None:
        """Log what is queued, flush, and end the stream (writes the ``.rrd`` footer)."""
        thread = self._thread
        if thread is None:
            return
        with self._cond:
            self._queue.append(None)
            self._cond.notify()
        thread.join(timeout)
        self._thread = None
        rec, self.rec = self.rec, None
        if rec is not None:
            try:
                rec.flush(timeout_sec=5.0)
                rec.disconnect()
            except Exception as exc:
                self.error = f"Rerun stream failed at the end ({type(exc).__name__}: {exc})"
                if self.on_event is not None:
                    self.on_event("warning", self.error)


def batch_floor(fits) -> tuple[np.ndarray, int]:
    """The noise floor per channel of the measurements of windows logged together, each sample
    once (the first window whole): at least one window's worth, and no sample counted twice
    when many overlapping windows go out in one send.  Returns the floor and the samples used."""
    parts, end = [], -np.inf
    for fit in fits:
        new = fit.t > end + 1e-7
        parts.append(fit.y[new])
        end = max(end, float(fit.t[-1]))
    y = np.concatenate(parts)
    return np.maximum(noise_floor(y), residual_floor(y)), y.shape[0]


def window_excess(fit, floor: np.ndarray, samples: int) -> tuple[np.ndarray, float]:
    """A window's residual RMS over the noise ``floor`` (estimated from ``samples`` samples) per
    channel, and the excess above which the window is above the floor
    (:func:`service.misfit.excess_limit`)."""
    rms = np.array([fit.channels[c].rms for c in CHANNELS])
    return rms / floor, excess_limit(fit.t.size, floor_precision(samples))


def _durations(seconds) -> np.ndarray:
    """Times in seconds as nanosecond durations, rounded: Rerun converts such an array at once,
    where it would convert a list one value at a time (and a float array by truncation)."""
    return np.rint(np.asarray(seconds, dtype=float) * 1e9).astype("timedelta64[ns]")


def viewer_listening(url: str, timeout: float = 1.0) -> bool:
    """Whether something accepts TCP connections at a ``rerun+http://host:port/...`` URL."""
    parts = urlsplit(url.removeprefix("rerun+"))
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 9876), timeout):
            return True
    except (OSError, ValueError):
        return False


def _disconnect_later(rec) -> None:
    """End a broken stream without waiting for it (rerun may wait seconds for a lost viewer)."""
    def end():
        try:
            rec.disconnect()
        except Exception:
            pass
    threading.Thread(target=end, name="rerun disconnect", daemon=True).start()
