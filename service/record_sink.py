"""``--record OUT.mcap``: everything ingested and every window result in one recording.

``/imu`` and ``/flight`` are written as the flight recorder writes them
(:class:`service.recorder.Recorder`); each window result goes to ``/results``
as JSON (schema ``spinfit.WindowResult``), logged at the telemetry time the
result became known (the newest sample ingested then), so the file stays in
time order; the window's own span is in the message.  The open chunk is
flushed at least every ``flush_interval`` seconds by a timer, so a killed
service loses at most that much.
"""

from __future__ import annotations

import threading
from typing import Mapping

from replay.recording import RecordingWriter

from .recorder import Recorder
from .result_model import RESULT_SCHEMA_NAME, result_json_schema

RESULTS_TOPIC = "/results"


class RecordSink:
    """Writes frames (ingest thread) and window results (worker thread) to one MCAP file.

    Parameters
    ----------
    path : str or Path
    metadata : mapping
        Metadata records written first (vehicle, instruments, settings...).
    flush_interval : float
        Longest time (s) between flushes.
    """

    def __init__(self, path, metadata: Mapping[str, Mapping[str, object]] | None = None,
                 flush_interval: float = 0.5):
        self.path = str(path)
        self._writer = RecordingWriter(path, metadata)
        self._recorder = Recorder(self._writer, flush_interval)
        self._schema = (RESULT_SCHEMA_NAME, result_json_schema())
        self._lock = threading.Lock()
        self._dirty = False
        self._last_t = 0.0
        self._closed = False
        self._stop = threading.Event()
        self.results = 0
        self.flushes = 0
        self._timer = threading.Thread(target=self._flush_loop, args=(flush_interval,),
                                       name="record flush", daemon=True)
        self._timer.start()

    def write_frames(self, frames) -> None:
        if not frames:
            return
        with self._lock:
            if self._closed:
                return
            self._recorder.write(frames)
            self._last_t = max(self._last_t, frames[-1].t_us * 1e-6)
            self._dirty = True

    def write_result(self, result) -> None:
        """A :class:`service.worker.WindowResult` to ``/results``."""
        with self._lock:
            if self._closed:
                return
            t = max(self._last_t, result.t_end)
            self._writer.write(RESULTS_TOPIC, result.to_dict(), t, schema=self._schema)
            self.results += 1
            self._dirty = True

    def _flush_loop(self, interval: float) -> None:
        while not self._stop.wait(interval):
            with self._lock:
                if self._dirty and not self._closed:
                    self._writer.flush()
                    self.flushes += 1
                    self._dirty = False

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {**self._recorder.counts, "results_written": self.results, "timer_flushes": self.flushes}

    def close(self, counters: Mapping[str, int] | None = None) -> None:
        """Append the ``ingest`` record (counters) and finish the file."""
        self._stop.set()
        self._timer.join()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            record = dict(counters or {})
            record["results_written"] = self.results
            self._recorder.finish(record)
