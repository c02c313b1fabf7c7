"""The one settings object of a running service (``spinfit serve``, ``spinfit demo``).

Everything the source, the worker, the sinks and the REST API need to know
is here, as plain values; :func:`service.pipeline.build_pipeline` turns it
into running parts and :func:`service.api.app.create_app` serves it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Mapping

from estimator.data import Vehicle
from estimator.errors import SpinfitError
from estimator.fitting.filter_error import METHODS, PROCESS_NOISE_KINDS, unknown_kinds

from .serial_source import DEFAULT_BAUD
from .worker import ESTIMATORS, MIN_SAMPLES

AUTO = "auto"
"""The default estimator: recursive where it pays (:data:`RECURSIVE_OVERLAP`), exact windows elsewhere."""

RECURSIVE_OVERLAP = 4
"""``auto`` takes the recursive estimator when a window holds at least this many steps
(``step <= window / 4``): each sample then lies in four windows or more, and an exact fit
would propagate it again in each; with less overlap exact warm starts cost little more."""

WIRE_RESOLUTION = 1e-6
"""Seconds: the serial frames' time resolution (microseconds); no two samples are closer."""


class SettingsError(SpinfitError, ValueError):
    """Settings that cannot run together."""


@dataclass(frozen=True)
class Settings:
    """How to run the service.

    Parameters
    ----------
    serial : str, optional
        Serial device or pyserial URL to read telemetry frames from.
    baud : int
        Baud rate of ``serial``.
    replay : str, optional
        Recording (MCAP) to replay instead of a serial port.
    speed : float
        Replay speed, times real time (0: as fast as it is read).
    vehicle : Vehicle, optional
        The vehicle; required with ``serial``, taken from the recording's
        metadata with ``replay`` when not given.
    instruments : mapping, optional
        Instrument handbook values (``gyro_wn``...); with ``replay`` the
        recording's ``instruments`` record is used when this is ``None``.
    effects, fix, free, guess : tuple of str
        Model options, as ``spinfit fit`` takes them.
    weights : str, optional
        Explicit channel weights ``q=1,r=1,ay=1,az=1`` (default: maximum likelihood).
    window, step : float
        Window length and spacing (s of telemetry time).
    estimator : str
        ``auto`` (the default: ``recursive`` when ``step <= window / 4``, else ``windows``;
        :attr:`estimator_used`), ``windows`` (each window fitted exactly) or ``recursive``
        (each window updated from the previous one, its new samples propagated once:
        :mod:`estimator.windows.recursive`; a window it cannot update is fitted exactly).
    method : str
        ``output-error`` (the default) or ``filter-error`` (each window's output-error fit then
        fitted by the filter-error method, :class:`estimator.windows.policy.WindowFitter`; the
        windows are then fitted exactly, ``auto`` resolves to ``windows``).
    process_noise : tuple of str
        With ``filter-error``: the kinds of process noise estimated, ``gusts`` and ``moment``
        (both by default).
    max_backlog : int
        Complete windows that may wait for the fitter.  From a serial source, when more
        are waiting the oldest are skipped (and counted), so the worker catches up with
        real time and memory stays bounded; a replay waits instead, and every window is
        fitted.
    history : int
        Window results kept for ``GET /coefficients``.
    host, port : str, int
        Where the REST API listens (127.0.0.1 by default: not on the network).
    token : str, optional
        Bearer token required by the endpoints that change the model and by ``GET /diagnosis``.
    token_reads : bool
        The token is required by every endpoint, the reads too (needs ``token``).
    allowed_hosts : tuple of str
        Host header names accepted besides those of ``host`` (:func:`service.api.guards.allowed_hosts`);
        ``*`` accepts any.
    rerun : str
        ``off``, ``spawn``, ``save:PATH.rrd`` or ``connect[:URL]``.
    record : str, optional
        MCAP file that keeps everything ingested and every window result.
    flush_interval : float
        Longest time (s) between flushes of ``record``.
    """

    serial: str | None = None
    baud: int = DEFAULT_BAUD
    replay: str | None = None
    speed: float = 1.0
    vehicle: Vehicle | None = None
    instruments: Mapping[str, float] | None = None
    effects: tuple[str, ...] = ()
    fix: tuple[str, ...] = ()
    free: tuple[str, ...] = ()
    guess: tuple[str, ...] = ()
    weights: str | None = None
    window: float = 0.5
    step: float = 0.25
    estimator: str = AUTO
    method: str = "output-error"
    process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS
    max_backlog: int = 1
    history: int = 10_000
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None
    token_reads: bool = False
    allowed_hosts: tuple[str, ...] = ()
    rerun: str = "off"
    record: str | None = None
    flush_interval: float = 0.5
    extra_metadata: Mapping[str, Mapping[str, object]] = field(default_factory=dict)

    def __post_init__(self):
        if (self.serial is None) == (self.replay is None):
            raise SettingsError("give exactly one source: a serial port or a recording to replay")
        if self.serial is not None and self.vehicle is None:
            raise SettingsError("a serial source needs the vehicle (--vehicle FILE.json)")
        for name in ("window", "step", "flush_interval"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SettingsError(f"{name} {v!r}: expected a positive number of seconds")
        if self.estimator not in (AUTO,) + ESTIMATORS:
            raise SettingsError(f"estimator {self.estimator!r}: expected one of {', '.join((AUTO,) + ESTIMATORS)}")
        if self.method not in METHODS:
            raise SettingsError(f"method {self.method!r}: expected one of {', '.join(METHODS)}")
        if not self.process_noise:
            raise SettingsError(f"process noise (none): expected some of {', '.join(PROCESS_NOISE_KINDS)}")
        why = unknown_kinds(self.process_noise)
        if why:
            raise SettingsError(why)
        if self.method == "filter-error" and self.estimator == "recursive":
            raise SettingsError("--estimator recursive updates output-error fits: with --method filter-error every "
                                "window is fitted exactly (--estimator windows or auto)")
        if self.method == "filter-error" and self.weights is not None:
            raise SettingsError("--method filter-error estimates the measurement noise: it takes no --weights")
        if self.window < MIN_SAMPLES * WIRE_RESOLUTION:
            raise SettingsError(f"--window {self.window:g} s cannot hold {MIN_SAMPLES} samples, the fewest a window "
                                f"is fitted with (samples are at least {WIRE_RESOLUTION * 1e6:g} us apart): give a "
                                "longer window")
        if self.step < WIRE_RESOLUTION:
            raise SettingsError(f"--step {self.step:g} s is below the telemetry's time resolution "
                                f"({WIRE_RESOLUTION * 1e6:g} us): give a longer step")
        if self.estimator == "recursive" and not self.step < self.window:
            raise SettingsError(f"--estimator recursive updates each window from the one before: the windows must "
                                f"overlap (--step {self.step:g} s < --window {self.window:g} s)")
        if not (math.isfinite(self.speed) and self.speed >= 0):
            raise SettingsError(f"speed {self.speed!r}: expected a finite number >= 0")
        for name in ("max_backlog", "history"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise SettingsError(f"{name} {v!r}: expected a positive integer")
        if not (isinstance(self.port, int) and 0 <= self.port <= 65535):
            raise SettingsError(f"port {self.port!r}: expected 0 .. 65535")
        if self.token is not None and not self.token:
            raise SettingsError("an empty token would let anybody change the model; omit --token or give one")
        if self.token_reads and self.token is None:
            raise SettingsError("--token-reads protects the reads with the token: give --token T too")

    @property
    def estimator_used(self) -> str:
        """The estimator that fits the windows: ``estimator``, with ``auto`` resolved."""
        if self.estimator != AUTO:
            return self.estimator
        if self.method == "filter-error":
            return "windows"
        return "recursive" if self.step * RECURSIVE_OVERLAP <= self.window * (1 + 1e-9) else "windows"

    @property
    def source_kind(self) -> str:
        return "serial" if self.serial is not None else "replay"

    @property
    def source_name(self) -> str:
        return self.serial if self.serial is not None else str(self.replay)


def same_file(a: str, b: str) -> bool:
    """Whether two paths name one file (through symlinks, ``..`` or hard links)."""
    try:
        if os.path.exists(a) and os.path.exists(b):
            return os.path.samefile(a, b)
        return os.path.realpath(a) == os.path.realpath(b)
    except OSError:
        return False


def check_writable(option: str, path: str) -> None:
    """Fail now, in one line, if ``path`` cannot be created or overwritten (for ``option``)."""
    if not path:
        raise SettingsError(f"{option}: no path given")
    if os.path.isdir(path):
        raise SettingsError(f"{option}{path}: is a directory; give a file path")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise SettingsError(f"{option}{path}: cannot be written: no such directory {os.path.dirname(path) or '.'}")
    target = path if os.path.exists(path) else folder
    if not os.access(target, os.W_OK):
        raise SettingsError(f"{option}{path}: cannot be written: permission denied")


def check_files(settings: Settings) -> None:
    """Fail now, in one line, on an output file that cannot be written or that is an input:
    ``--record`` or ``--rerun save:PATH`` naming the replayed recording (or each other) would
    destroy it (checked through symlinks and other spellings of the path)."""
    named = [("--replay ", settings.replay)] if settings.replay is not None else []
    outputs = []
    if settings.record is not None:
        outputs.append(("--record ", settings.record))
    if settings.rerun.startswith("save:"):
        outputs.append(("--rerun save:", settings.rerun[len("save:"):]))
    for option, path in outputs:
        for other, earlier in named:
            if same_file(path, earlier):
                raise SettingsError(f"{option}{path} is the same file as {other}{earlier}: writing it would destroy "
                                    f"{'the input' if other.startswith('--replay') else 'the other output'}; "
                                    "give another path")
        check_writable(option, path)
        named.append((option, path))
