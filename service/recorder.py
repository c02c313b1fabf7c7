"""The flight recorder: frames from a source into a recording (recording-format.md).

IMU frames go to ``/imu`` and flight-condition frames to ``/flight`` with
``t = t_us * 1e-6`` s.  Chunks are flushed at least every ``flush_interval``
seconds, so a recorder killed outright loses at most that much; a clean
finish appends the ingest counters as the ``ingest`` metadata record.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from typing import Callable

from replay.frames import Frame, ImuFrame
from replay.recording import RecordingWriter

from .serial_source import FrameSource

INGEST_RECORD = "ingest"


class Recorder:
    """Writes frames to a :class:`replay.recording.RecordingWriter`.

    Parameters
    ----------
    writer : RecordingWriter
        Receives the messages; :meth:`finish` closes it.
    flush_interval : float
        Longest time (s) between chunk flushes while frames arrive.

    Attributes
    ----------
    counts : Counter
        ``imu_written``, ``flight_written``, ``imu_nonfinite``,
        ``flight_nonfinite`` (frames with a NaN or infinite value: counted,
        not written), ``flushes``.
    """

    def __init__(self, writer: RecordingWriter, flush_interval: float = 0.5,
                 clock: Callable[[], float] = time.monotonic):
        self.writer = writer
        self.flush_interval = flush_interval
        self._clock = clock
        self._last_flush = clock()
        self._unflushed = 0
        self.counts = Counter(imu_written=0, flight_written=0, imu_nonfinite=0,
                              flight_nonfinite=0, flushes=0)

    def write(self, frames: list[Frame]) -> None:
        """Write frames (any mix of types, in arrival order)."""
        w = self.writer
        isfinite = math.isfinite
        for f in frames:
            imu = isinstance(f, ImuFrame)
            values = f[2:]
            if not all(map(isfinite, values)):
                self.counts["imu_nonfinite" if imu else "flight_nonfinite"] += 1
                continue
            t = f.t_us * 1e-6
            if imu:
                w.add_imu(t, *values)
                self.counts["imu_written"] += 1
            else:
                w.add_flight(t, *values)
                self.counts["flight_written"] += 1
            self._unflushed += 1
        self.tick()

    def tick(self) -> None:
        """Flush the open chunk if it is older than ``flush_interval``."""
        now = self._clock()
        if now - self._last_flush >= self.flush_interval:
            if self._unflushed:
                self.writer.flush()
                self.counts["flushes"] += 1
                self._unflushed = 0
            self._last_flush = now

    def finish(self, counters: dict[str, int] | None = None) -> None:
        """Append the ``ingest`` record (source counters and ours) and close the file."""
        record = dict(counters or {})
        record.update(self.counts)
        self.writer.add_metadata(INGEST_RECORD, record)
        self.writer.close()

    def run(self, source: FrameSource, stop: threading.Event | None = None,
            duration: float | None = None, poll: float = 0.1) -> dict[str, int]:
        """Record from a started ``source`` until ``stop`` is set, ``duration``
        seconds have passed or the source ends; then stop the source, write
        what it still held and finish the file.

        Returns
        -------
        dict
            The counters written to the ``ingest`` record.
        """
        stop = stop or threading.Event()
        end = None if duration is None else self._clock() + duration
        try:
            while not stop.is_set() and not source.done:
                wait = poll if end is None else max(0.0, min(poll, end - self._clock()))
                self.write(source.read(wait))
                if end is not None and self._clock() >= end:
                    break
        finally:
            source.stop()
            try:
                while not source.done:
                    self.write(source.read(0))
            finally:
                counters = dict(source.stats())
                counters.update(self.counts)
                self.finish(counters)
        return counters
