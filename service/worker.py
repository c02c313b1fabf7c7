"""The sliding-window worker: incoming samples -> a fit every ``step`` seconds.

Windows lie on the grid ``[t0 + k step, t0 + k step + window)`` of telemetry
time, ``t0`` the first IMU sample of the stream.  A window is complete when a
sample at or after its end has arrived (or the stream has ended) and the
flight conditions reach its last sample; they are interpolated linearly
onto the IMU times.

Threads: :meth:`WindowWorker.add_frames` is called by the ingest thread and
only appends under a short lock; the fits run in the worker's own thread.
From a live source (``skip=True``), when complete windows pile up faster than
they are fitted, only the newest ``max_backlog`` are kept and the older ones
are skipped and counted, so the worker follows real time, ingest never waits,
and memory stays bounded.  From a replay (``skip=False``) no window is
skipped: the ingest thread waits in :meth:`WindowWorker.wait_room` until the
worker has taken the windows that wait (backpressure), so every window is
fitted, however fast the recording is read.

How each window is fitted from the one before (warm starts, fresh fits,
recursive updates, and when one gives way to another) is the estimator's
window policy, :class:`estimator.windows.policy.WindowFitter`; the worker
buffers, keeps the window grid and runs the fits in its thread.  The model
can change at any time; the next window uses the new one.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

import numpy as np

from estimator.data import FlightData, Vehicle
from estimator.errors import DataError, FitError, SpinfitError
from estimator.fitting.filter_error import PROCESS_NOISE_KINDS
from estimator.fitting.output_error import parameters_for
from estimator.fitting.result import FitResult
from estimator.model.model import Model
from estimator.model.parameters import ParameterSet
from estimator.windows.policy import Estimator, Start, WindowFitter
from estimator.windows.recursive import AHEAD
from replay.frames import FlightFrame, ImuFrame

from .options import FitSetup
from .result_model import finite
from .window_buffer import Series

TIME_TOL = 1e-7
"""Seconds: well below the wire's 1 us time resolution."""

MIN_SAMPLES = 20
"""A window with fewer IMU samples is not fitted."""

ESTIMATORS = tuple(e.value for e in Estimator)
"""Exact window fits, or recursive updates of the previous window's (:class:`estimator.windows.policy.Estimator`)."""


class ShortWindow(DataError):
    """A window that holds fewer than :data:`MIN_SAMPLES` IMU samples (said once, then counted)."""


@dataclass(frozen=True)
class WindowResult:
    """A fitted window.

    Attributes
    ----------
    index : int
        Result number from 0.
    window : int
        Window number ``k`` on the grid of the current stream.
    t_start, t_end : float
        First and last sample time of the window (s).
    V, qbar, p : float
        Mean flight conditions over the window (m/s, Pa, rad/s).
    start : Start
        ``warm`` or ``cold`` (exact fits), ``recursive`` (updated).
    fallback : str or None
        Why a recursive update or a warm start was abandoned.
    model_version : int
    completed_at : float
        Wall-clock time of the result (Unix s).
    latency : float
        Wall seconds from the window becoming complete to its result.
    summary : dict
        The fit as ``spinfit fit --json`` has it (non-finite numbers as None).
    fit : FitResult or None
        The fit itself (kept for the newest results only).
    data : FlightData or None
        The window's data (kept for the newest results only).
    """

    index: int
    window: int
    t_start: float
    t_end: float
    V: float
    qbar: float
    p: float
    start: Start
    fallback: str | None
    model_version: int
    completed_at: float
    latency: float
    summary: dict = field(repr=False)
    fit: FitResult | None = field(default=None, repr=False, compare=False)
    data: FlightData | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        """``spinfit fit --json`` plus the window fields."""
        out = finite({
            "index": self.index, "window": self.window, "t_start": self.t_start, "t_end": self.t_end,
            "V": self.V, "qbar": self.qbar, "p": self.p, "start": self.start, "fallback": self.fallback,
            "model_version": self.model_version, "completed_at": self.completed_at,
            "latency": self.latency})
        out.update(self.summary)
        return out

    def value(self, name: str) -> float:
        return self.summary["parameters"][name]["value"]

    def sigma(self, name: str) -> float | None:
        return self.summary["parameters"][name]["sigma"]

    def stripped(self) -> "WindowResult":
        """This result without the arrays (for long histories)."""
        return replace(self, fit=None, data=None)


class WindowWorker:
    """Fits sliding windows of incoming frames in a thread of its own.

    Parameters
    ----------
    setup : FitSetup
        The starting model and parameter set (:func:`service.options.setup`).
    vehicle : Vehicle
    window, step : float
        Window length and spacing (s).
    instruments : mapping, optional
        Handbook values given to instrument parameters of effects added later.
    weights : mapping, optional
        Explicit channel weights (default maximum likelihood).
    max_backlog : int
        Complete windows that may wait; older ones are skipped.
    history : int
        Results kept for :meth:`results` (without their arrays).
    keep_recent : int
        Newest results kept with their fit and data (:meth:`recent`).
    estimator : str
        ``"windows"`` (every window fitted exactly) or ``"recursive"``
        (:class:`estimator.windows.policy.Estimator`).
    method : str
        ``"output-error"`` or ``"filter-error"`` (:class:`estimator.windows.policy.WindowFitter`).
    process_noise : tuple of str
        With ``"filter-error"``: the kinds of process noise estimated (both by default).
    skip : bool
        True (a live source, which cannot wait): windows beyond ``max_backlog`` are skipped.
        False (a replay): none is; the producer calls :meth:`wait_room` before it adds more.
    """

    def __init__(self, setup: FitSetup, vehicle: Vehicle, *, window: float = 0.5, step: float = 0.25,
                 instruments: Mapping[str, float] | None = None,
                 weights: Mapping[str, float] | None = None, max_backlog: int = 1,
                 history: int = 10_000, keep_recent: int = 8, clock: Callable[[], float] = time.monotonic,
                 estimator: str = "windows", method: str = "output-error",
                 process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS, skip: bool = True):
        if estimator not in ESTIMATORS:
            raise DataError(f"estimator {estimator!r}: expected one of {', '.join(ESTIMATORS)}")
        if not (window > 0 and step > 0):
            raise DataError(f"window {window} s and step {step} s must be positive")
        if max_backlog < 1:
            raise DataError(f"max_backlog {max_backlog}: expected at least 1")
        if estimator == "recursive" and not step < window:
            raise DataError(f"the recursive estimator updates each window from the one before: the windows must "
                            f"overlap (step {step} s < window {window} s)")
        self.vehicle = vehicle
        self.estimator = estimator
        self._fitter = WindowFitter(estimator=estimator, weights=weights, method=method,   # the fit thread's own
                                    process_noise=process_noise)
        self.method = method
        self.window, self.step = float(window), float(step)
        self.weights = weights
        self.max_backlog = int(max_backlog)
        self.skip = bool(skip)
        self._producer_waits = False   # the ingest thread waits in wait_room()
        self._told_short = False       # a window with too few samples has been said
        self._clock = clock
        self._initial = setup.params
        self._instruments = dict(instruments or {})
        self._model, self._template = setup.model, setup.params
        self._version = 0
        restart = max(self.window, 1.0)
        self._imu = Series(4, restart)
        self._flight = Series(3, restart)
        self._t0: float | None = None
        self._next = 0                 # next window number not yet fitted nor skipped
        self._ready_wall: dict[int, float] = {}
        self._seen_complete = -1
        self._finished = False
        self._busy = False
        self._stopping = False
        self._results: deque[WindowResult] = deque(maxlen=history)
        self._recent: deque[WindowResult] = deque(maxlen=keep_recent)
        self._counts = Counter(fitted=0, skipped=0, failed=0, warm=0, cold=0, recursive=0, fallbacks=0,
                               restarts=0)
        self.last_error: str | None = None
        self.error: BaseException | None = None
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._listeners: list[Callable[[WindowResult], None]] = []
        self._event_listeners: list[Callable[[str, str], None]] = []

    # -- lifecycle ---------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="window worker", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop after the fit in progress (waits up to ``timeout`` s for it)."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def subscribe(self, listener: Callable[[WindowResult], None]) -> None:
        """Call ``listener(result)`` (from the worker thread) for every new result."""
        self._listeners.append(listener)

    def unsubscribe(self, listener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    def on_event(self, listener: Callable[[str, str], None]) -> None:
        """Call ``listener(level, message)`` for model changes, skips and failures."""
        self._event_listeners.append(listener)

    def _emit(self, level: str, message: str) -> None:
        for listener in list(self._event_listeners):
            try:
                listener(level, message)
            except Exception:
                pass

    # -- ingest side ---------------------------------------------------------------
    def add_frames(self, frames) -> None:
        """Take frames (any mix of IMU and flight frames, in arrival order)."""
        imu = [f for f in frames if type(f) is ImuFrame]
        fl = [f for f in frames if type(f) is FlightFrame]
        events = []
        with self._cond:
            if fl:
                a = np.array(fl, dtype=float)
                if self._flight.extend(a[:, 1] * 1e-6, a[:, 2:]):
                    events.append(("warning", "flight-condition times went back: a new stream"))
            if imu:
                a = np.array(imu, dtype=float)
                if self._imu.extend(a[:, 1] * 1e-6, a[:, 2:]):
                    self._restart()
                    events.append(("warning", "IMU times went back: a new stream; the window grid starts over"))
                if self._t0 is None and len(self._imu):
                    self._t0 = self._imu.first_t
            events += self._drop_backlog()
            self._cond.notify_all()
        for e in events:
            self._emit(*e)

    def finish_input(self) -> None:
        """The stream has ended: the last windows are complete."""
        with self._cond:
            self._finished = True
            events = self._drop_backlog()
            self._cond.notify_all()
        for e in events:
            self._emit(*e)

    def wait_room(self, timeout: float | None = None) -> bool:
        """For a producer that can wait (a replay): block until at most ``max_backlog`` windows
        that can be fitted are waiting.  Returns False on timeout, or at once when the worker is
        stopping or not running (it would never make room)."""
        end = None if timeout is None else self._clock() + timeout
        with self._cond:
            while self._t0 is not None and self._ready() - self._next + 1 > self.max_backlog:
                if self._stopping or self.error is not None or not self.running:
                    return False
                left = None if end is None else end - self._clock()
                if left is not None and left <= 0:
                    return False
                self._producer_waits = True
                try:
                    self._cond.wait(0.25 if left is None else min(left, 0.25))
                finally:
                    self._producer_waits = False
            return True

    def _restart(self) -> None:
        """The sender's clock went back: windows of the old stream not fitted yet are skipped."""
        self._counts["restarts"] += 1
        self._counts["skipped"] += max(0, self._seen_complete - self._next + 1)
        self._t0 = None
        self._next = 0
        self._seen_complete = -1
        self._ready_wall.clear()

    # -- the window grid (under the lock) --------------------------------------------
    def _start_of(self, k: int) -> float:
        return self._t0 + k * self.step

    def _imu_complete(self) -> int:
        """Newest window number whose IMU samples are all in (-1: none)."""
        last = self._imu.last_t
        if self._t0 is None or last is None:
            return -1
        if self._finished:
            last += 1.5 * (self._imu.median_interval() or 0.0)
        return int(np.floor((last - self._t0 - self.window + TIME_TOL) / self.step))

    def _ready(self) -> int:
        """Newest window number that can be fitted now."""
        k = self._imu_complete()
        if k < 0 or self._finished:
            return k
        fl = self._flight.last_t
        if fl is None:
            return -1
        dt = self._imu.median_interval() or 0.0
        kf = int(np.floor((fl + dt - self._t0 - self.window + 2 * TIME_TOL) / self.step))
        return min(k, kf)

    def _drop_backlog(self) -> list[tuple[str, str]]:
        """Skip the complete windows beyond ``max_backlog``; trim the samples no window needs."""
        if self._t0 is None:
            return []
        newest = self._imu_complete()
        now = self._clock()
        first = self._seen_complete + 1 if not self.skip else max(self._seen_complete + 1,
                                                                  newest - self.max_backlog + 1)
        for k in range(first, newest + 1):
            self._ready_wall[k] = now
        self._seen_complete = max(self._seen_complete, newest)
        events = []
        oldest = newest - self.max_backlog + 1
        if self.skip and oldest > self._next:
            n = oldest - self._next
            self._counts["skipped"] += n
            events.append(("info", f"behind real time: skipped {n} window{'s' if n > 1 else ''} "
                                   f"(next fitted starts at {self._start_of(oldest):.3f} s)"))
            self._next = oldest
        for k in [k for k in self._ready_wall if k < self._next]:
            del self._ready_wall[k]
        start = self._start_of(self._next) - TIME_TOL
        self._imu.trim_before(start)
        self._flight.trim_before(start, keep=2)
        return events

    def _window_data(self, k: int) -> FlightData:
        a = self._start_of(k) - TIME_TOL
        t, y = self._imu.between(a, a + self.window)
        if t.size < MIN_SAMPLES:
            raise ShortWindow(f"window {a:.3f} s holds {t.size} IMU samples; at least {MIN_SAMPLES} are needed")
        ft = self._flight.t
        if ft.size == 0:
            raise DataError("no flight-condition frames (/flight) have arrived")
        tol = self._flight.median_interval() or self.window
        if ft[0] > t[0] + tol:
            raise DataError(f"flight conditions start at {ft[0]:.3f} s, after the window's first sample at {t[0]:.3f} s")
        return self._with_conditions(t, y)

    def _with_conditions(self, t: np.ndarray, y: np.ndarray) -> FlightData:
        """Samples copied out of the buffer (finite, times increasing), the flight conditions
        interpolated onto their times (from finite values)."""
        ft, fv = self._flight.t, self._flight.values
        cond = [np.interp(t, ft, fv[:, i]) for i in range(3)]
        return FlightData.from_checked(t, y, cond[0], cond[1], cond[2], self.vehicle)

    def _ahead(self, k: int, ready: int, data: FlightData) -> FlightData | None:
        """The samples after window ``k`` that the ready windows up to ``ready`` hold, up to
        :data:`estimator.windows.recursive.AHEAD` window lengths, where the recursion will propagate
        the window's new samples (it takes these with them); else None."""
        if ready <= k or not self._fitter.wants_ahead(data):   # the fit thread's own: this runs there
            return None
        a = self._start_of(k) + self.window - TIME_TOL
        t, y = self._imu.between(a, min(self._start_of(ready) + self.window, a + AHEAD * self.window) - TIME_TOL)
        if t.size < 2:
            return None
        try:
            return self._with_conditions(t, y)
        except DataError:                    # the window's own fit says what is wrong, if anything
            return None

    def _take_job(self):
        """The next window to fit, or None (under the lock)."""
        ready = self._ready()
        if self._t0 is None or self._next > ready:
            return None
        k = self._next
        self._next += 1
        if self._producer_waits and ready - self._next + 1 <= self.max_backlog:
            self._cond.notify_all()                  # room for the producer (wait_room)
        ready_wall = self._ready_wall.pop(k, self._clock())
        try:
            data = self._window_data(k)
        except DataError as exc:
            return k, exc, None, None, None, ready_wall, None
        return k, data, self._model, self._template, self._version, ready_wall, self._ahead(k, ready, data)

    # -- the fit thread ------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while True:
                with self._cond:
                    job = None
                    while job is None:
                        if self._stopping:
                            return
                        job = self._take_job()
                        if job is None:
                            self._cond.notify_all()          # idle: wake wait_idle()
                            self._cond.wait(0.25)
                    self._busy = True
                try:
                    self._do(job)
                finally:                  # wait_idle() is woken above, when no window is left
                    with self._cond:
                        self._busy = False
        except BaseException as exc:                          # never die silently
            self.error = exc
            self.last_error = f"worker stopped: {type(exc).__name__}: {exc}"
            self._emit("error", self.last_error)

    def _do(self, job) -> None:
        k, data, model, template, version, ready_wall, ahead = job
        if isinstance(data, DataError):
            if isinstance(data, ShortWindow):
                if self._told_short:                 # a window too short for the rate: said once
                    with self._cond:
                        self._counts["failed"] += 1
                    return
                self._told_short = True
                self._failed(k, f"{data} (later windows this short are counted as failed, not said again; "
                                "give a longer --window)")
                return
            self._failed(k, str(data))
            return
        try:
            done = self._fitter.fit(model, template, data, ahead)
        except (SpinfitError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self._failed(k, f"{type(exc).__name__}: {exc}" if not isinstance(exc, SpinfitError) else str(exc))
            return
        fitted, start, fallback = done.result, done.start, done.fallback
        if done.notice:
            self._emit("info", done.notice)
        now = self._clock()
        with self._cond:
            result = WindowResult(
                index=self._counts["fitted"], window=k, t_start=float(data.t[0]), t_end=float(data.t[-1]),
                V=float(data.V.mean()), qbar=float(data.qbar.mean()), p=float(data.p.mean()),
                start=start, fallback=fallback, model_version=version, completed_at=time.time(),
                latency=max(0.0, now - ready_wall), summary=fitted.to_dict(), fit=fitted, data=data)
            self._counts["fitted"] += 1
            self._counts[start] += 1
            self._counts["fallbacks"] += fallback is not None
            self._results.append(result.stripped())
            self._recent.append(result)
        if fallback:
            what = (f"{fallback}; refitted exactly" if start == Start.WARM else
                    f"warm start abandoned ({fallback}); fitted from data guesses")
            self._emit("warning", f"window {result.t_start:.3f}-{result.t_end:.3f} s: {what}")
        for w in fitted.warnings:
            self._emit("warning", f"window {result.t_start:.3f}-{result.t_end:.3f} s: {w}")
        for listener in list(self._listeners):
            try:
                listener(result)
            except Exception as exc:
                self._emit("warning", f"result listener failed: {type(exc).__name__}: {exc}")

    def _failed(self, k: int, reason: str) -> None:
        with self._cond:
            self._counts["failed"] += 1
            self.last_error = f"window {k}: {reason}"
        self._emit("warning", f"window {k} not fitted: {reason}")

    # -- the model --------------------------------------------------------------------
    def _template_for(self, model: Model) -> ParameterSet:
        """The user's options where they apply, handbook values for new instrument parameters."""
        out = parameters_for(model, self._initial)
        for name, value in self._instruments.items():
            if name in out and name not in self._initial and out[name].tie is None:
                out = out.with_value(name, out[name].declaration.clipped(value))
        return out

    def _change_model(self, change: Callable[[Model], Model], what: str) -> Model:
        with self._cond:
            model = change(self._model)          # raises ModelError for a change that cannot be made
            template = self._template_for(model)
            if not template.free_names:
                raise FitError(f"the model {model} would have no free parameter")
            self._model, self._template = model, template
            self._version += 1
            version = self._version
        self._emit("info", f"model {version}: {what}; now {model} (from the next window)")
        return model

    def add_effect(self, name: str) -> Model:
        """Add a catalog effect (raises ModelError: unknown or already there)."""
        return self._change_model(lambda m: m.with_effect(name), f"added {name}")

    def remove_effect(self, name: str) -> Model:
        """Remove an effect (raises ModelError if it is not in the model)."""
        return self._change_model(lambda m: m.without_effect(name), f"removed {name}")

    def model_state(self) -> tuple[Model, ParameterSet, int]:
        """The current model, its starting parameter set and its version."""
        with self._cond:
            return self._model, self._template, self._version

    # -- results and counters ---------------------------------------------------------
    def latest(self) -> WindowResult | None:
        with self._cond:
            return self._results[-1] if self._results else None

    def results(self, since: float | None = None, limit: int | None = None,
                after: int | None = None) -> list[WindowResult]:
        """Results oldest first: those whose window ends after ``since`` (s) and whose
        :attr:`~WindowResult.index` is after ``after``; at most the first ``limit`` of them
        (so a client pages forwards, each page's last index the next page's ``after``)."""
        return self.page(since, limit, after)[0]

    def page(self, since: float | None = None, limit: int | None = None,
             after: int | None = None) -> tuple[list[WindowResult], int]:
        """:meth:`results`, and the index of the oldest result still held, read together: the
        worker keeps the newest ``history`` results, so those before it are gone (the number
        fitted, when none is held)."""
        with self._cond:
            first = self._results[0].index if self._results else self._counts["fitted"]
            out = [r for r in self._results if (since is None or r.t_end > since)
                   and (after is None or r.index > after)]
        return (out[:limit] if limit else out), first

    def recent(self) -> list[WindowResult]:
        """The newest results with their fit and data (for diagnosis), oldest first."""
        with self._cond:
            return list(self._recent)

    @property
    def skipped(self) -> int:
        """Windows skipped so far (the count :meth:`stats` gives, without the rest)."""
        with self._cond:
            return self._counts["skipped"]

    def stats(self) -> dict:
        with self._cond:
            ready = self._ready()
            newest = self._imu_complete()
            return {
                **self._counts,
                "pending": max(0, newest - self._next + 1),
                "ready": max(0, ready - self._next + 1),
                "busy": self._busy,
                "imu_received": self._imu.received, "imu_rejected": self._imu.rejected,
                "flight_received": self._flight.received, "flight_rejected": self._flight.rejected,
                "imu_buffered": len(self._imu), "flight_buffered": len(self._flight),
                "first_t": self._t0, "last_t": self._imu.last_t,
            }

    def idle(self) -> bool:
        """No fit running and no window ready."""
        with self._cond:
            return self._is_idle()

    def _is_idle(self) -> bool:
        return not self._busy and (self._t0 is None or self._next > self._ready())

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until every window that can be fitted has been; False on timeout."""
        end = None if timeout is None else self._clock() + timeout
        with self._cond:
            while not self._is_idle():
                if self.error is not None or not self.running:
                    return False
                left = None if end is None else end - self._clock()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(0.1 if left is None else min(left, 0.1))
            return True
