"""Source -> frames -> window worker -> results -> sinks, wired and run.

:func:`build_pipeline` turns :class:`service.settings.Settings` into a
:class:`Pipeline`: the frame source (serial port or recording), the
:class:`service.worker.WindowWorker`, and the sinks (Rerun stream,
``--record`` file).  The ingest thread moves frames from the source to the
worker and the recorder; the worker fits in its own thread and hands every
result to the sinks and to whoever subscribed (the REST API's event stream).
A replay waits for the worker, so every window is fitted at any speed; a live
serial source never waits, and the worker skips the windows it cannot keep up
with (and counts them).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from functools import partial
from typing import Callable

import numpy as np

from estimator.model.rigid_body import STATE_NAMES
from replay.recording import Recording, read_recording
from replay.schemas import FLIGHT_TOPIC, IMU_TOPIC

from .options import parse_weights, setup
from .record_sink import RecordSink
from .rerun_sink import RerunSink
from .serial_source import FrameSource, RecordingSource, SerialSource
from .settings import Settings, SettingsError, check_files
from .worker import MIN_SAMPLES, TIME_TOL, WindowWorker


class EventLog:
    """Recent service events ``(unix time, level, message)``, passed on to listeners."""

    def __init__(self, maxlen: int = 200):
        self._items: deque[tuple[float, str, str]] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._listeners: list[Callable[[str, str], None]] = []

    def __call__(self, level: str, message: str) -> None:
        with self._lock:
            self._items.append((time.time(), level, message))
            listeners = list(self._listeners)
        for listener in listeners:
            try:
                listener(level, message)
            except Exception:
                pass

    def source(self, message: str) -> None:
        """For :class:`SerialSource`'s ``on_event`` (port lost, reopened)."""
        self("warning", f"source: {message}")

    def listen(self, listener: Callable[[str, str], None]) -> None:
        self._listeners.append(listener)

    def recent(self, n: int = 20) -> list[tuple[float, str, str]]:
        with self._lock:
            return list(self._items)[-n:]

    def last(self, prefix: str = "") -> str | None:
        with self._lock:
            for _, _, m in reversed(self._items):
                if m.startswith(prefix):
                    return m
        return None


class Pipeline:
    """A running service: a source, the ingest thread, the worker and the sinks.

    Use :func:`build_pipeline`.  :meth:`open` opens the source (errors here
    are the user's: a bad port, an unreadable file); :meth:`start` starts
    the threads; :meth:`stop` stops everything and finishes the files.
    """

    def __init__(self, settings: Settings, source: FrameSource, worker: WindowWorker, events: EventLog,
                 rerun: RerunSink, record: Callable[[], RecordSink] | None = None):
        self.settings = settings
        self.source = source
        self.worker = worker
        self.events = events
        self.rerun = rerun
        self.record: RecordSink | None = None
        self._make_record = record
        self.started_at: float | None = None
        self.ingest_error: str | None = None
        self._opened = self._stopped = False
        self._state = "not started"
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        events.listen(rerun.log_text)
        worker.on_event(events)
        worker.subscribe(self._sink)

    # -- lifecycle ----------------------------------------------------------------
    def open(self) -> None:
        """Open the source, then the ``--record`` file (raises a SpinfitError subclass with a
        one-line reason; a port that cannot be opened leaves no file behind)."""
        with self._lock:
            if not self._opened:
                self.source.start()
                try:
                    if self._make_record is not None:
                        self.record = self._make_record()
                except BaseException:
                    self.source.stop()
                    raise
                self._opened = True
                self._state = "running"

    def start(self) -> None:
        """Open the source if needed and start ingest and the worker."""
        self.open()
        with self._lock:
            if self._thread is not None:
                return
            self.started_at = time.time()
            self.worker.start()
            self._thread = threading.Thread(target=self._ingest, name="ingest", daemon=True)
            self._thread.start()
        self.events("info", f"{self.settings.source_kind} source {self.settings.source_name}: ingest started; "
                            f"model {self.worker.model_state()[0]}; windows of {self.settings.window:g} s "
                            f"every {self.settings.step:g} s, {self.settings.estimator_used} estimator, "
                            f"{self.settings.method}")

    def wait_input(self, timeout: float | None = None) -> bool:
        """Wait until the source has ended by itself (a replay read to its end) and ingest
        has handed every frame to the worker.  False on timeout, or before :meth:`start`."""
        if self._thread is None:
            return False
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def finish_input(self, timeout: float | None = 60.0) -> bool:
        """End the input: stop the source, let ingest hand over what it held, and wait
        until every complete window is fitted.  False if that took longer than ``timeout``."""
        self.source.stop()
        if self._thread is not None:
            self._thread.join(timeout)
        self.worker.finish_input()
        return self.worker.wait_idle(timeout)

    def stop(self) -> None:
        """Stop the worker, the source and ingest; finish the recording and the Rerun stream.

        Windows not fitted yet are not fitted (:meth:`finish_input` first fits them).
        """
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
        try:
            self.worker.stop()                  # after the fit in progress; windows still waiting stay unfitted
            self.source.stop()
        finally:
            if self._thread is not None:
                self._thread.join(5.0)
            if self.record is not None:
                self.record.close(self._counters())
            self.rerun.close()
            self._state = "stopped"

    # -- threads --------------------------------------------------------------------
    def _ingest(self) -> None:
        src = self.source
        try:
            while True:
                if not src.live:                # a replay waits for the worker: every window is fitted
                    self.worker.wait_room()
                frames = src.read(0.1)
                if frames:
                    self.worker.add_frames(frames)
                    if self.record is not None:
                        self.record.write_frames(frames)
                elif src.done:
                    break
            self._state = "ended"
            self.events("info", "source ended: every frame received has been handed to the worker")
        except Exception as exc:                        # never die silently
            self.ingest_error = f"{type(exc).__name__}: {exc}"
            self._state = "failed"
            self.events("error", f"ingest stopped: {self.ingest_error}")
        finally:
            self.worker.finish_input()

    def _sink(self, result) -> None:
        """Called by the worker thread with every result."""
        if self.record is not None:
            try:
                self.record.write_result(result)
            except Exception as exc:
                self.events("error", f"--record: cannot write a result ({type(exc).__name__}: {exc})")
        if self.rerun.active:
            self.rerun.log_window(result, skipped=self.worker.skipped)

    # -- status ------------------------------------------------------------------------
    def source_state(self) -> str:
        """``running``, ``connected``, ``reconnecting``, ``ended``, ``failed``, ``stopped``."""
        src = self.source
        if self.ingest_error or getattr(src, "error", None) is not None:
            return "failed"
        if self._state in ("stopped", "ended", "not started"):
            return self._state
        if hasattr(src, "connected"):
            return "connected" if src.connected else "reconnecting"
        return self._state

    def _counters(self) -> dict[str, int]:
        out = {k: v for k, v in self.source.stats().items() if isinstance(v, int)}
        w = self.worker.stats()
        out.update({f"windows_{k}": w[k] for k in ("fitted", "skipped", "failed")})
        return out

    def health(self) -> dict:
        state = self.source_state()
        worker_ok = self.worker.running and self.worker.error is None
        if self._stopped:
            status = "stopped"
        elif state in ("running", "connected", "ended") and worker_ok:
            status = "ok"
        else:
            status = "degraded"
        src = self.source
        error = self.ingest_error or (str(src.error) if getattr(src, "error", None) is not None else None)
        model, _, version = self.worker.model_state()
        return {
            "status": status,
            "uptime_s": 0.0 if self.started_at is None else time.time() - self.started_at,
            "source": {"kind": self.settings.source_kind, "name": self.settings.source_name,
                       "state": state, "error": error, "last_event": self.events.last("source")},
            "model": {"effects": list(model.effects), "version": version, "description": str(model)},
            "worker": {"running": self.worker.running, "busy": self.worker.stats()["busy"],
                       "last_error": self.worker.last_error},
            "rerun": {"target": self.settings.rerun, "active": self.rerun.active, "error": self.rerun.error},
            "record": None if self.record is None else self.record.path,
            "events": [{"time": t, "level": lvl, "message": m} for t, lvl, m in self.events.recent(10)],
        }

    def ingest(self) -> dict:
        w = self.worker.stats()
        return {
            "source": {"kind": self.settings.source_kind, "name": self.settings.source_name,
                       "state": self.source_state(),
                       "counters": {k: v for k, v in self.source.stats().items() if isinstance(v, int)}},
            "samples": {k: w[k] for k in ("imu_received", "imu_rejected", "flight_received", "flight_rejected",
                                         "imu_buffered", "flight_buffered", "first_t", "last_t")},
            "windows": {k: w[k] for k in ("fitted", "skipped", "failed", "pending", "warm", "cold",
                                         "recursive", "fallbacks", "restarts")},
            "record": None if self.record is None else self.record.counts(),
        }


def check_replay(rec: Recording, settings: Settings, free: int) -> None:
    """Refuse, in one line, a replay in which no window could be fitted: no usable ``/imu`` or
    ``/flight`` message, a recording shorter than one window, a window that holds fewer samples
    than its ``free`` parameters need (never fewer than :data:`service.worker.MIN_SAMPLES`), or
    a step shorter than the sample interval (windows that repeat each other)."""
    name = settings.replay
    n = rec.imu_t.size
    if n == 0:
        raise SettingsError(f"{name} has no usable {IMU_TOPIC} message: there is nothing to fit")
    if rec.flight_t.size == 0:
        raise SettingsError(f"{name} has no usable {FLIGHT_TOPIC} message (flight conditions): no window "
                            "can be fitted")
    need = max(MIN_SAMPLES, free)
    if n < need:
        raise SettingsError(f"{name} has {n} usable {IMU_TOPIC} message{'s' if n != 1 else ''}; a window "
                            f"needs at least {need}")
    dt = float(np.median(np.diff(rec.imu_t)))
    span = float(rec.imu_t[-1] - rec.imu_t[0]) + 1.5 * dt     # as the worker ends a stream
    if span + TIME_TOL < settings.window:
        raise SettingsError(f"{name} holds {rec.duration:.3f} s of {IMU_TOPIC} samples, shorter than one "
                            f"window (--window {settings.window:g} s): no window would be fitted")
    held = int(np.floor(settings.window / dt + 1e-6))
    if held < need:
        raise SettingsError(f"--window {settings.window:g} s holds {held} sample{'s' if held != 1 else ''} at "
                            f"this recording's {1 / dt:.0f} Hz; a window needs at least {need} (the model has "
                            f"{free} free parameters; never fewer than {MIN_SAMPLES} samples): give --window "
                            f"{need * dt:.3g} or more")
    if settings.step < dt * (1 - 1e-6):
        raise SettingsError(f"--step {settings.step:g} s is shorter than this recording's sample interval "
                            f"({dt * 1e3:.3g} ms): windows would repeat the same samples; give --step "
                            f"{dt:.3g} or more")


def build_pipeline(settings: Settings, on_event: Callable[[str, str], None] | None = None) -> Pipeline:
    """Everything :class:`Settings` describes, ready to :meth:`Pipeline.start`.

    Reads the recording (``replay``), builds the model from the options and
    opens the Rerun stream (the ``--record`` file is created by
    :meth:`Pipeline.open`, once the source is open); raises a SpinfitError subclass with a one-line reason
    for anything that cannot work.  ``on_event(level, message)`` hears every
    service event (the CLI prints them).
    """
    check_files(settings)
    events = EventLog()
    if on_event is not None:
        events.listen(on_event)
    metadata: dict = {}
    if settings.replay is not None:
        rec = read_recording(settings.replay)
        for line in rec.report.lines():
            events("warning", f"{settings.replay}: {line}")
        vehicle = settings.vehicle or rec.vehicle()
        instruments = dict(settings.instruments if settings.instruments is not None else rec.instruments())
        metadata.update({k: v for k, v in rec.metadata.items() if k not in ("ingest", "truth")})
        source: FrameSource = RecordingSource(rec, settings.speed)
    else:
        vehicle = settings.vehicle
        instruments = dict(settings.instruments or {})
        source = SerialSource(settings.serial, settings.baud, on_event=events.source)
    fs = setup(settings.effects, list(settings.fix), list(settings.free), list(settings.guess), instruments)
    if settings.replay is not None:
        check_replay(rec, settings, len(fs.params.free_names))
    worker = WindowWorker(fs, vehicle, window=settings.window, step=settings.step, instruments=instruments,
                          weights=parse_weights(settings.weights), max_backlog=settings.max_backlog,
                          history=settings.history, estimator=settings.estimator_used, method=settings.method,
                          process_noise=settings.process_noise, skip=source.live)
    metadata["vehicle"] = vehicle.as_dict()
    if instruments:
        metadata["instruments"] = instruments
    metadata["service"] = {"source": settings.source_name, "effects": ",".join(fs.model.effects),
                           "window": settings.window, "step": settings.step}
    metadata.update(settings.extra_metadata)
    coefficients = [n for n in fs.params.free_names if n not in STATE_NAMES]
    rerun = RerunSink(settings.rerun, coefficients=coefficients, on_event=events)
    record = None if settings.record is None else partial(RecordSink, settings.record, metadata,
                                                          settings.flush_interval)
    return Pipeline(settings, source, worker, events, rerun, record)
