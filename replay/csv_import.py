"""A flight computer's CSV log (and a second logger's, joined on time) as a spinfit recording.

What a log needs to become a recording (``docs/real-flights.md`` walks through it):

- **Columns by name.** ``--map t=COL,q=COL,r=COL,ay=COL,az=COL,p=COL,...``: each
  target (:data:`TARGETS`) from a column of the file, ``-COL`` for the column with
  its sign flipped; columns not mapped are ignored, whatever the device adds.
- **Units.** ``--units q=deg/s,ay=g,...`` (:data:`UNITS`); a target without a unit is in
  SI already (s, rad/s, m/s^2, m/s, m, Pa).
- **Time stamps.** The log's own time base is kept (a window at 12 s is 12 s in the log).
  A stamp equal to the one before (a duplicate) or earlier (a step back) is reported and
  its row dropped; a gap is reported and kept as a gap, never interpolated over.
- **Flight conditions.** ``V`` from a speed column, the air from an altitude (``h`` above
  sea level, or ``h_agl`` with the site's elevation) or a static pressure ``P`` through the
  standard atmosphere (:mod:`estimator.atmosphere`), ``qbar = rho V^2 / 2``; ``p`` from
  the roll gyro, low-passed.  A barometer that misreads near Mach 1 can be replaced by
  the integral of the speed, scaled to meet it at apogee (``altitude_from="speed"``).
- **The coast**, from the logger's state column or from burnout (the axial specific force
  ``ax`` turns negative) to apogee (the highest altitude), unless a span is given.
- **The axes**, checked against the data (:mod:`replay.axis_check`) before anything is written.

All arithmetic is in SI units; the recording is written by :class:`~replay.RecordingWriter`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from estimator.atmosphere import at_altitude, at_pressure
from estimator.data import Vehicle
from estimator.decimation import cutoff
from estimator.decimation import decimate as decimate_imu
from estimator.errors import DataError

from .errors import RecordingError
from .recording import RecordingWriter

G0 = 9.80665
FT = 0.3048

UNITS: dict[str, tuple[str, float]] = {
    "s": ("time", 1.0), "ms": ("time", 1e-3), "us": ("time", 1e-6), "ns": ("time", 1e-9),
    "rad/s": ("rate", 1.0), "deg/s": ("rate", math.pi / 180.0),
    "m/s^2": ("acceleration", 1.0), "g": ("acceleration", G0),
    "m/s": ("speed", 1.0), "ft/s": ("speed", FT),
    "m": ("length", 1.0), "ft": ("length", FT),
    "Pa": ("pressure", 1.0), "hPa": ("pressure", 100.0), "kPa": ("pressure", 1000.0),
}
"""Unit name -> (what it measures, factor to SI)."""

TARGETS: dict[str, tuple[str, str]] = {
    "t": ("time", "sample time"),
    "q": ("rate", "pitch rate (about body y)"),
    "r": ("rate", "yaw rate (about body z)"),
    "p": ("rate", "roll rate (about body x, forward)"),
    "ay": ("acceleration", "lateral specific force along body y (right)"),
    "az": ("acceleration", "lateral specific force along body z (down)"),
    "ax": ("acceleration", "axial specific force along body x (burnout: it turns negative)"),
    "V": ("speed", "speed along the path"),
    "h": ("length", "altitude above sea level"),
    "h_agl": ("length", "altitude above the launch site (add --site-elevation)"),
    "P": ("pressure", "static pressure"),
    "state": ("text", "the logger's flight state (the coast is its 'coast' rows)"),
}
"""What a column can be mapped to: target -> (what it measures, meaning)."""

IMU_TARGETS = ("q", "r", "ay", "az", "p")
SI = {"time": "s", "rate": "rad/s", "acceleration": "m/s^2", "speed": "m/s", "length": "m", "pressure": "Pa"}

GAP = 2.5
"""An interval longer than this many median intervals is a gap (reported, kept)."""

FLIGHT_RATE = 100.0
"""Rate (Hz) of the ``/flight`` messages written, at most the IMU's."""

ROLL_CUTOFF = 20.0
"""Cut-off (Hz) of the zero-phase low-pass applied to the roll rate before it becomes ``p``
(structural vibration is not spin), at most 0.4 of the IMU's Nyquist frequency."""

COAST_STATE = "coast"
"""The value of a logger's state column during the coast (Altus Metrum's ``state_name``)."""


@dataclass(frozen=True)
class Column:
    """One mapped column: its name in the file and the sign it is taken with."""

    name: str
    sign: float = 1.0

    def __str__(self):
        return ("-" if self.sign < 0 else "") + self.name


@dataclass(frozen=True)
class FileMap:
    """How one file's columns map to the targets, and their units.

    Attributes
    ----------
    columns : dict
        target -> :class:`Column`.
    units : dict
        target -> unit name (:data:`UNITS`); a target not named is in SI.
    """

    columns: Mapping[str, Column]
    units: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def parse(cls, mapping: str | Mapping[str, str], units: str | Mapping[str, str] | None = None) -> "FileMap":
        """From ``"t=time,q=gyro_pitch,r=-gyro_yaw"`` and ``"q=deg/s,r=deg/s"`` (or dicts of the same).

        Examples
        --------
        >>> from replay.csv_import import FileMap
        >>> m = FileMap.parse("t=time,q=gyro_pitch,r=-gyro_yaw", "q=deg/s,r=deg/s")
        >>> str(m.columns["r"]), m.columns["r"].sign, m.units["q"]
        ('-gyro_yaw', -1.0, 'deg/s')
        >>> FileMap.parse("t=time,w=gyro")
        Traceback (most recent call last):
        ...
        replay.errors.RecordingError: --map w=gyro: unknown target 'w'; targets are t, q, r, p, ay, az, ax, V, h, h_agl, P, state
        """
        items = _pairs(mapping, "--map")
        columns = {}
        for target, name in items.items():
            if target not in TARGETS:
                raise RecordingError(f"--map {target}={name}: unknown target {target!r}; targets are "
                                     f"{', '.join(TARGETS)}")
            sign = -1.0 if name.startswith("-") else 1.0
            name = name[1:].strip() if sign < 0 else name
            if not name:
                raise RecordingError(f"--map {target}=: no column named")
            if sign < 0 and TARGETS[target][0] in ("time", "text"):
                raise RecordingError(f"--map {target}=-{name}: a {TARGETS[target][0]} column has no sign to flip")
            columns[target] = Column(name, sign)
        unit_items = _pairs(units or {}, "--units")
        for target, unit in unit_items.items():
            if target not in TARGETS:
                raise RecordingError(f"--units {target}={unit}: unknown target {target!r}")
            if unit not in UNITS:
                raise RecordingError(f"--units {target}={unit}: unknown unit; units are {', '.join(UNITS)}")
            kind = TARGETS[target][0]
            if UNITS[unit][0] != kind:
                raise RecordingError(f"--units {target}={unit}: {target} is a {kind}, {unit} a {UNITS[unit][0]}")
        return cls(columns, unit_items)

    def factor(self, target: str) -> float:
        """The factor that takes the target's column to SI units, its sign included."""
        unit = self.units.get(target)
        scale = 1.0 if unit is None else UNITS[unit][1]
        return self.columns[target].sign * scale

    def spec(self) -> tuple[str, str]:
        """The ``--map`` and ``--units`` texts that give this mapping."""
        return (",".join(f"{k}={v}" for k, v in self.columns.items()),
                ",".join(f"{k}={v}" for k, v in self.units.items()))


def _pairs(spec, option: str) -> dict[str, str]:
    if isinstance(spec, Mapping):
        return {str(k).strip(): str(v).strip() for k, v in spec.items()}
    out = {}
    for item in str(spec).split(","):
        item = item.strip()
        if not item:
            continue
        key, eq, value = item.partition("=")
        if not eq or not key.strip() or not value.strip():
            raise RecordingError(f"{option} {item!r}: expected TARGET=VALUE")
        if key.strip() in out:
            raise RecordingError(f"{option}: {key.strip()} given twice")
        out[key.strip()] = value.strip()
    return out


# -- reading a CSV file ----------------------------------------------------------------


@dataclass
class Table:
    """A CSV file's columns as text, with what was wrong with its rows.

    Attributes
    ----------
    path : Path
    names : list of str
        Column names, as in the header (leading ``#`` and spaces removed).
    rows : list of list of str
        The rows with as many fields as the header.
    notes : list of str
        Rows dropped and why.
    """

    path: Path
    names: list
    rows: list
    notes: list = field(default_factory=list)

    def numbers(self, name: str) -> np.ndarray:
        """The column ``name`` as floats (NaN where a field is not a number)."""
        i = self.index(name)
        out = np.empty(len(self.rows))
        for k, row in enumerate(self.rows):
            try:
                out[k] = float(row[i])
            except ValueError:
                out[k] = np.nan
        return out

    def text(self, name: str) -> np.ndarray:
        i = self.index(name)
        return np.array([row[i].strip() for row in self.rows])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise RecordingError(f"{self.path.name} has no column {name!r}; its columns are "
                                 f"{', '.join(self.names)}") from None


def read_table(path) -> Table:
    """Read a CSV log: the first non-empty line is the header (a leading ``#`` is dropped; a
    header of one field over rows of several is split at spaces), every field stripped; a row
    with another number of fields (a cut last row) is dropped and noted.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Table

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from replay.csv_import import read_table
    >>> path = Path(tempfile.mkdtemp()) / "log.csv"
    >>> _ = path.write_text("# MET Acc Vel\\n0.00, 1.0, 2.0\\n0.02, 1.5, 3.0\\n0.04, 2.0\\n")
    >>> table = read_table(path)
    >>> table.names, table.numbers("Vel").tolist(), table.notes
    (['MET', 'Acc', 'Vel'], [2.0, 3.0], ['log.csv: row 4 has 2 fields, the header 3: dropped (a cut row)'])
    """
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except FileNotFoundError:
        raise RecordingError(f"no such file: {path}") from None
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {exc.strerror or exc}") from None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), 1) if line.strip()]
    if len(lines) < 2:
        raise RecordingError(f"{path.name} has no rows under a header")
    parsed = csv.reader([line for _, line in lines])
    head = [h.strip().lstrip("#").strip() for h in next(parsed)]
    body = [[f.strip() for f in row] for row in parsed]
    width = max(len(r) for r in body[:50])
    if len(head) == 1 and width > 1:
        head = head[0].split()
    head = [h for h in head if h] if len(head) > width else head
    rows, notes = [], []
    for (n, _), row in zip(lines[1:], body):
        if len(row) == len(head):
            rows.append(row)
        else:
            notes.append(f"{path.name}: row {n} has {len(row)} fields, the header {len(head)}: dropped (a cut row)")
    if len(notes) > 3:
        notes = notes[:2] + [f"{path.name}: {len(notes) - 2} more rows with the wrong number of fields dropped"]
    return Table(path, head, rows, notes)


# -- time stamps -------------------------------------------------------------------------


@dataclass(frozen=True)
class TimeCheck:
    """What was wrong with a file's time stamps.

    Attributes
    ----------
    keep : ndarray of bool
        The rows kept: each stamp later than every one kept before it.
    duplicates : int
        Rows dropped because their stamp equals the last kept one.
    identical : int
        Of those, rows identical to the row kept (a logger writing a row twice).
    backward : int
        Rows dropped because their stamp is earlier than the last kept one.
    gaps : list of (float, float)
        ``(time, length)`` of every interval longer than :data:`GAP` median intervals (kept).
    median : float
        The median interval (s).
    """

    keep: np.ndarray
    duplicates: int
    identical: int
    backward: int
    gaps: list
    median: float

    def lines(self, name: str, span: tuple | None = None) -> list[str]:
        """What to report of file ``name``; the gaps only inside ``span`` (s), when given."""
        out = []
        gaps = [g for g in self.gaps if span is None or span[0] <= g[0] <= span[1]]
        if self.duplicates:
            same = (f" ({self.identical} of them identical to the row before)" if self.identical else "")
            out.append(f"{name}: {self.duplicates} rows repeat the time stamp before{same}: dropped")
        if self.backward:
            out.append(f"{name}: {self.backward} rows step back in time: dropped")
        if gaps:
            longest = max(gaps, key=lambda g: g[1])
            out.append(f"{name}: {len(gaps)} gap{'s' if len(gaps) != 1 else ''} longer than {GAP * self.median * 1e3:.3g} ms "
                       f"({GAP:g} median intervals of {self.median * 1e3:.3g} ms), the longest "
                       f"{longest[1] * 1e3:.3g} ms at {longest[0]:.3f} s: kept as gaps (not interpolated)")
        return out


def check_times(t: np.ndarray, rows: Sequence | None = None) -> TimeCheck:
    """Keep each row whose stamp is later than every one kept before it; count the rest; find the gaps.

    Parameters
    ----------
    t : ndarray (N,)
        Time stamps (s), in file order.
    rows : sequence, optional
        The rows themselves, to tell identical repeats.

    Returns
    -------
    TimeCheck

    Examples
    --------
    >>> import numpy as np
    >>> from replay.csv_import import check_times
    >>> c = check_times(np.array([0.0, 0.01, 0.01, 0.02, 0.015, 0.03, 0.10, 0.11]))
    >>> c.keep.tolist(), c.duplicates, c.backward, [(round(a, 3), round(b, 3)) for a, b in c.gaps]
    ([True, True, False, True, False, True, True, True], 1, 1, [(0.03, 0.07)])
    """
    t = np.asarray(t, dtype=float)
    keep = np.zeros(t.size, dtype=bool)
    last = -np.inf
    last_i = -1
    dup = ident = back = 0
    for i, v in enumerate(t):
        if not math.isfinite(v):
            continue
        if v > last:
            keep[i] = True
            last, last_i = v, i
        elif v == last:
            dup += 1
            if rows is not None and rows[i] == rows[last_i]:
                ident += 1
        else:
            back += 1
    tk = t[keep]
    h = np.diff(tk)
    median = float(np.median(h)) if h.size else 0.0
    big = np.flatnonzero(h > GAP * median) if h.size else np.array([], dtype=int)
    return TimeCheck(keep, dup, ident, back, [(float(tk[i]), float(h[i])) for i in big], median)


# -- the import ----------------------------------------------------------------------------


@dataclass
class Imported:
    """A log made into recording arrays (SI units, body axes, the log's time base).

    Attributes
    ----------
    imu_t, imu : ndarray (N,), (N, 4)
        IMU times and ``q, r, ay, az`` over the span.
    flight_t, flight : ndarray (M,), (M, 3)
        ``V, qbar, p`` on a uniform grid over the span.
    mach, altitude : ndarray (M,)
        On the flight grid (altitude above sea level, m).
    span : (float, float)
        The span written (s).
    coast : (float, float) or None
        The coast found in the log, and how (``coast_how``).
    axes : AxisCheck
    notes : list of str
        What the import did and found, line by line.
    source : dict
        The ``source`` metadata record: files, mapping, options.
    """

    imu_t: np.ndarray
    imu: np.ndarray
    flight_t: np.ndarray
    flight: np.ndarray
    mach: np.ndarray
    altitude: np.ndarray
    span: tuple
    coast: tuple | None
    coast_how: str
    axes: object
    notes: list
    source: dict

    def write(self, path, vehicle: Vehicle | None = None) -> Path:
        """Write the recording (with ``vehicle`` as its ``vehicle`` record, when given)."""
        meta = {"source": self.source}
        if vehicle is not None:
            meta = {"vehicle": vehicle.as_dict(), **meta}
        with RecordingWriter(path, meta) as w:
            w.add_arrays(self.imu_t, self.imu, self.flight_t, self.flight)
        return Path(path)


def _series(table: Table, fmap: FileMap, target: str) -> np.ndarray:
    return table.numbers(fmap.columns[target].name) * fmap.factor(target)


def _lowpass(t: np.ndarray, y: np.ndarray, cutoff: float) -> np.ndarray:
    """Zero-phase second-order low-pass of ``y`` sampled at ``t`` (resampled uniformly and back)."""
    from scipy.signal import butter, sosfiltfilt
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    cut = min(cutoff, 0.4 * 0.5 / dt)
    if grid.size < 16:
        return y
    sos = butter(2, cut / (0.5 / dt), output="sos")
    return np.interp(t, grid, sosfiltfilt(sos, np.interp(grid, t, y)))


def find_coast(t: np.ndarray, *, state: np.ndarray | None = None, ax: np.ndarray | None = None,
               ax_t: np.ndarray | None = None, altitude: np.ndarray | None = None,
               altitude_t: np.ndarray | None = None) -> tuple[float, float, str]:
    """The coast: the logger's own ``coast`` rows, or burnout to apogee.

    Parameters
    ----------
    t : ndarray
        The times of ``state`` (s).
    state : ndarray of str, optional
        The logger's flight state per row (:data:`COAST_STATE` during the coast).
    ax, ax_t : ndarray, optional
        Axial specific force (m/s^2) and its times: burnout is the first time after its
        peak that it turns negative (low-passed at 5 Hz: drag decelerates the coasting vehicle).
    altitude, altitude_t : ndarray, optional
        Altitude and its times: apogee is its highest point after burnout.

    Returns
    -------
    (start, end, how) : float, float, str

    Examples
    --------
    >>> import numpy as np
    >>> from replay.csv_import import find_coast
    >>> t = np.arange(0, 30, 0.01)
    >>> ax = np.where(t < 5, 80.0, -9.0)
    >>> h = 300 * t - 5 * t ** 2
    >>> a, b, how = find_coast(t, ax=ax, ax_t=t, altitude=h, altitude_t=t)
    >>> round(a, 2), round(b, 2), how
    (5.04, 29.99, 'burnout (the axial specific force turns negative) to apogee (the highest altitude)')
    """
    if state is not None:
        rows = np.flatnonzero(state == COAST_STATE)
        if rows.size == 0:
            raise RecordingError(f"the state column never reads {COAST_STATE!r} (it reads "
                                 f"{', '.join(dict.fromkeys(state.tolist()))}); give --start and --end")
        first = rows[0]
        after = np.flatnonzero(state[first:] != COAST_STATE)
        last = first + (after[0] - 1 if after.size else state.size - first - 1)
        return float(t[first]), float(t[last]), f"the logger's state column ({COAST_STATE!r} rows)"
    if ax is None or altitude is None:
        raise RecordingError("cannot find the coast: map the logger's state column (state=COL), or the axial "
                             "accelerometer (ax=COL) and an altitude (h, h_agl or P), or give --start and --end")
    smooth = _lowpass(ax_t, ax, 5.0)
    peak = int(np.argmax(smooth))
    neg = np.flatnonzero(smooth[peak:] < 0)
    if neg.size == 0:
        raise RecordingError("cannot find burnout: the axial specific force never turns negative after its peak; "
                             "give --start")
    burnout = float(ax_t[peak + neg[0]])
    after = altitude_t >= burnout
    if not after.any():
        raise RecordingError(f"no altitude after burnout at {burnout:.3f} s; give --end")
    apogee = float(altitude_t[after][int(np.argmax(altitude[after]))])
    return (burnout, apogee,
            "burnout (the axial specific force turns negative) to apogee (the highest altitude)")


def import_csv(files: Sequence, maps: Sequence[FileMap], *, site_elevation: float | None = None,
               start: float | None = None, end: float | None = None, altitude_from: str = "column",
               check_axes: bool = True, decimate: int = 1) -> Imported:
    """Read a log (and a second logger's, joined on time) and make the recording's arrays.

    Parameters
    ----------
    files : sequence of path
        The IMU log, and optionally a second log with the flight conditions.
    maps : sequence of FileMap
        One per file.  The first must map ``t, q, r, ay, az, p``; ``V`` and one of ``h``,
        ``h_agl``, ``P`` may be in either (``t`` too, in the second).
    site_elevation : float, optional
        The launch site's elevation above sea level (m): needed with ``h_agl``.
    start, end : float, optional
        The span to write (s, in the log's time); default the coast found in the log.
    altitude_from : {"column", "speed"}
        The altitude as the column gives it, or the integral of the speed from the launch,
        scaled to meet the column at apogee (a barometer that misreads near Mach 1, an
        altitude that drifts).
    check_axes : bool
        Refuse axes that the data show to be left-handed or swapped (:mod:`replay.axis_check`).
    decimate : int
        Keep every ``decimate``-th IMU sample, after a zero-phase anti-alias low-pass at 0.8 of
        the new Nyquist frequency over the whole log (:mod:`estimator.decimation`): a log sampled
        far faster than the motion brought to a rate the filter-error method can run at, its
        noise still white there.  1 (the default) writes every sample as logged.

    Returns
    -------
    Imported

    Examples
    --------
    >>> import tempfile
    >>> import numpy as np
    >>> from pathlib import Path
    >>> from replay.csv_import import FileMap, import_csv
    >>> t = np.arange(0, 4, 0.002)
    >>> lines = ["time_ms,wy,wz,wx,fy,fz,speed,alt"] + [
    ...     f"{1000 * s:.0f},{0.1 * np.sin(9 * s)},{0.1 * np.cos(9 * s)},0.5,0.0,0.0,{300 - 10 * s},{2000 + 300 * s}"
    ...     for s in t]
    >>> path = Path(tempfile.mkdtemp()) / "log.csv"
    >>> _ = path.write_text("\\n".join(lines))
    >>> fmap = FileMap.parse("t=time_ms,q=wy,r=wz,p=wx,ay=fy,az=fz,V=speed,h=alt", "t=ms")
    >>> out = import_csv([path], [fmap], start=0.5, end=3.5, check_axes=False)
    >>> out.imu_t[[0, -1]].tolist(), out.imu.shape, round(float(out.flight[0, 0]), 1)
    ([0.5, 3.5], (1501, 4), 295.0)
    """
    if len(files) != len(maps) or not 1 <= len(files) <= 2:
        raise RecordingError("one log, or two (the IMU log and a flight-conditions log), each with its mapping")
    if altitude_from not in ("column", "speed"):
        raise RecordingError(f"altitude from {altitude_from!r}: expected 'column' or 'speed'")
    tables = [read_table(f) for f in files]
    notes = [n for tb in tables for n in tb.notes]
    first = maps[0]
    missing = [k for k in ("t",) + IMU_TARGETS if k not in first.columns]
    if missing:
        raise RecordingError(f"the IMU log {tables[0].path.name} must map {', '.join(missing)} "
                             "(--map TARGET=COLUMN)")
    if len(maps) > 1 and "t" not in maps[1].columns:
        raise RecordingError(f"the second log {tables[1].path.name} must map its time column (t=COLUMN)")
    for target in ("V", "h", "h_agl", "P", "state", "ax"):
        owners = [i for i, m in enumerate(maps) if target in m.columns]
        if len(owners) > 1:
            raise RecordingError(f"{target} is mapped in both logs: map it in one")
    if not any("V" in m.columns for m in maps):
        raise RecordingError("no speed: map V=COLUMN (a speed along the path) in one of the logs")
    air = [k for k in ("h", "h_agl", "P") if any(k in m.columns for m in maps)]
    if len(air) != 1:
        raise RecordingError("the air: map exactly one of h (altitude above sea level), h_agl (above the site, "
                             f"with --site-elevation) or P (static pressure); got {', '.join(air) or 'none'}")
    air = air[0]
    if air == "h_agl" and site_elevation is None:
        raise RecordingError("the altitude is above the launch site (h_agl): give --site-elevation M, the "
                             "site's height above sea level")
    if altitude_from == "speed" and air == "P":
        raise RecordingError("the altitude from the speed meets an altitude at apogee: map h or h_agl, not P")

    # every file's time base, checked
    series = []   # per file: (t, kept rows' table, keep mask)
    for tb, fm in zip(tables, maps):
        t = _series(tb, fm, "t")
        check = check_times(t, tb.rows)
        series.append((t[check.keep], check))
    t_imu, imu_check = series[0]
    keep0 = imu_check.keep
    cols = {}
    for k in IMU_TARGETS + ("ax",):
        if k in first.columns:
            cols[k] = _series(tables[0], first, k)[keep0]
    good = np.all(np.isfinite(np.column_stack([cols[k] for k in IMU_TARGETS])), axis=1)
    if not good.all():
        notes.append(f"{tables[0].path.name}: {int((~good).sum())} rows with a field that is not a number: dropped")
        t_imu = t_imu[good]
        cols = {k: v[good] for k, v in cols.items()}
    if t_imu.size < 16:
        raise RecordingError(f"{tables[0].path.name} has {t_imu.size} usable rows")

    def take(target):
        """(times, values) of a target from whichever log maps it."""
        for (t, check), tb, fm in zip(series, tables, maps):
            if target in fm.columns:
                raw = tb.text(fm.columns[target].name) if target == "state" else _series(tb, fm, target)
                v = raw[check.keep]
                if target != "state":
                    ok = np.isfinite(v)
                    return t[ok], v[ok]
                return t, v
        return None

    tV, V = take("V")
    ta, a_col = take(air)
    if air == "h_agl":
        a_col = a_col + float(site_elevation)
    if altitude_from == "speed":
        a_col, how = _altitude_from_speed(tV, V, ta, a_col)
        ta = tV
        notes.append(how)

    # the coast
    coast = None
    coast_how = ""
    if start is None or end is None:
        state = take("state")
        ax = (t_imu, cols["ax"]) if "ax" in cols else take("ax")
        try:
            if state is not None:
                coast = find_coast(state[0], state=state[1])
            else:
                coast = find_coast(ta, ax=None if ax is None else ax[1], ax_t=None if ax is None else ax[0],
                                   altitude=a_col if air != "P" else -a_col, altitude_t=ta)
        except RecordingError as exc:
            raise RecordingError(f"{exc}") from None
        coast, coast_how = coast[:2], coast[2]
        notes.append(f"coast: {coast[0]:.3f} - {coast[1]:.3f} s, from {coast_how}")
    a = coast[0] if start is None else float(start)
    b = coast[1] if end is None else float(end)
    lo = max(t_imu[0], tV[0], ta[0])
    hi = min(t_imu[-1], tV[-1], ta[-1])
    a, b = max(a, lo), min(b, hi)
    if a < 0:
        notes.append(f"the recording starts at 0 s, not {a:.3f} s: a recording's times are never negative")
        a = 0.0
    if not b > a:
        raise RecordingError(f"the span {a:.3f} - {b:.3f} s is empty (the logs cover {lo:.3f} - {hi:.3f} s)")

    # flight conditions on a uniform grid over the span
    rate = min(FLIGHT_RATE, 1.0 / imu_check.median)
    grid = a + np.arange(int(np.floor((b - a) * rate + 1e-9)) + 1) / rate
    if grid[-1] < b - 1e-9:
        grid = np.append(grid, b)
    Vg = np.interp(grid, tV, V)
    if air == "P":
        atm = at_pressure(np.interp(grid, ta, a_col))
    else:
        try:
            atm = at_altitude(np.interp(grid, ta, a_col))
        except DataError as exc:
            raise RecordingError(f"the altitude: {exc}") from None
    p_smooth = _lowpass(t_imu, cols["p"], ROLL_CUTOFF)
    pg = np.interp(grid, t_imu, p_smooth)
    qbar = 0.5 * atm.density * Vg ** 2
    up = Vg > 0
    if not up.all():
        if not up[0]:
            raise RecordingError(f"the speed is not positive at the start of the span ({grid[0]:.3f} s)")
        last = int(np.argmin(up))
        notes.append(f"the speed is not positive from {grid[last]:.3f} s: the recording ends before")
        keep = np.arange(grid.size) < last
        grid, Vg, qbar, pg = grid[keep], Vg[keep], qbar[keep], pg[keep]
        atm_alt, sound = atm.altitude[keep], atm.speed_of_sound[keep]
        b = float(grid[-1]) if grid.size else a
    else:
        atm_alt, sound = atm.altitude, atm.speed_of_sound
    if grid.size < 2:
        raise RecordingError("fewer than two flight-condition samples with a positive speed in the span")
    for tb, (_, check) in zip(tables, series):
        notes += check.lines(tb.path.name, (a, b))
    imu = np.column_stack([cols[k] for k in ("q", "r", "ay", "az")])
    t_kept, p_kept = t_imu, p_smooth
    if decimate != 1:
        try:
            t_kept, imu = decimate_imu(t_imu, imu, decimate)
        except DataError as exc:
            raise RecordingError(f"--decimate: {exc}") from None
        p_kept = p_smooth[::int(decimate)]
        notes.append(f"IMU decimated {int(decimate)}x, low-passed first at "
                     f"{cutoff(1.0 / imu_check.median, int(decimate)):.3g} Hz (zero phase)")
    inside = (t_kept >= a) & (t_kept <= b)
    imu = imu[inside]
    it = t_kept[inside]
    if it.size < 2:
        raise RecordingError(f"fewer than two IMU samples in {a:.3f} - {b:.3f} s")
    notes.append(f"IMU: {it.size} samples in {a:.3f} - {b:.3f} s (median interval {imu_check.median * 1e3:.3g} ms); "
                 f"/flight: {grid.size} samples at {rate:.4g} Hz, p low-passed at "
                 f"{min(ROLL_CUTOFF, 0.2 / imu_check.median):.3g} Hz")

    from .axis_check import check_axes as axis_test
    p_imu = p_kept[inside]
    axes = axis_test(it, imu, p_imu, np.interp(it, grid, qbar))
    notes += axes.lines()
    if check_axes and axes.wrong:
        raise RecordingError(axes.refusal(first))
    source = {"importer": "spinfit import csv", "files": ", ".join(Path(f).name for f in files),
              "altitude": f"{air} ({'integral of the speed, scaled at apogee' if altitude_from == 'speed' else 'as logged'})",
              "span": f"{a:.6f} - {b:.6f}", "axes": axes.verdict}
    if decimate != 1:
        source["decimate"] = f"{int(decimate)} (anti-alias low-pass at {cutoff(1.0 / imu_check.median, int(decimate)):.4g} Hz)"
    for i, fm in enumerate(maps):
        m, u = fm.spec()
        source[f"map{i + 1 if i else ''}"] = m
        source[f"units{i + 1 if i else ''}"] = u
    if site_elevation is not None:
        source["site_elevation"] = float(site_elevation)
    if coast is not None:
        source["coast"] = f"{coast[0]:.6f} - {coast[1]:.6f} ({coast_how})"
    return Imported(it, imu, grid, np.column_stack([Vg, qbar, pg]), Vg / sound, atm_alt, (a, b), coast,
                    coast_how, axes, notes, source)


def _altitude_from_speed(tV, V, ta, alt):
    """``h0 + k integral V dt``: ``h0`` the altitude at the launch (the speed's first positive
    sample), ``k`` such that it meets the logged altitude at apogee."""
    moving = np.flatnonzero(V > 0)
    if moving.size == 0:
        raise RecordingError("the speed is never positive: no altitude from it")
    i0 = moving[0]
    path = np.concatenate(([0.0], np.cumsum(0.5 * (V[1:] + V[:-1]) * np.diff(tV))))
    path = path - path[i0]
    t_launch = tV[i0]
    h0 = float(np.interp(t_launch, ta, alt))
    after = ta >= t_launch
    k_apo = int(np.argmax(alt[after]))
    t_apo = float(ta[after][k_apo])
    near = after & (np.abs(ta - t_apo) <= 1.0)
    climb = float(np.mean(alt[near])) - h0
    travelled = float(np.mean(np.interp(ta[near], tV, path)))
    if not (climb > 0 and travelled > 0):
        raise RecordingError("the altitude from the speed: no climb to scale it to")
    k = climb / travelled
    h = h0 + k * np.where(tV >= t_launch, path, 0.0)
    return h, (f"altitude: the integral of the speed x {k:.4f} (meets the logged altitude at apogee, "
               f"{t_apo:.2f} s) + {h0:.0f} m at launch ({t_launch:.2f} s)")


__all__ = ["UNITS", "TARGETS", "Column", "FileMap", "Table", "read_table", "TimeCheck", "check_times",
           "Imported", "find_coast", "import_csv"]
