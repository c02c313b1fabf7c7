"""A batch's results on disk: one Parquet table, written as the rows come in, resumed on rerun.

While a batch runs, its rows go into small Parquet files in ``RESULTS.parquet.parts/``
(each written whole and renamed into place, so a part on disk is complete whatever
happens); when the batch ends, or is interrupted, the table and every part are merged into
``RESULTS.parquet`` (written whole and renamed too) and the parts removed.  A batch killed
outright leaves its parts, and the next run takes them in.

The table's metadata (``spinfit``) records the command and the options that decide its
numbers; a rerun with other options into the same file is refused, one that only adds
tasks (more seeds, more recordings) goes on.  A task counts as done when it has rows; with
``retry_errors`` a task whose row is an error is computed again, and its new rows replace
the old.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .errors import BatchError

META_KEY = b"spinfit"
FLUSH_SECONDS = 1.0
"""The longest the rows of finished tasks wait in memory before they are on disk."""


class ResultStore:
    """The results file of one batch (see module docstring).

    Parameters
    ----------
    path : str or Path
        ``RESULTS.parquet``.
    identity : dict
        The command and the options that decide the results.
    """

    def __init__(self, path, identity: dict):
        self.path = Path(path)
        self.parts = Path(f"{self.path}.parts")
        self.identity = identity
        self.buffer: list[dict] = []
        self.flushed = time.monotonic()
        self.written = 0
        self.count = 0

    # --- what is there already
    def tables(self) -> list[pa.Table]:
        """The table and the parts left by earlier runs, oldest first."""
        out = []
        if self.path.exists():
            out.append(self._read(self.path))
        if self.parts.is_dir():
            for p in sorted(self.parts.glob("part-*.parquet")):
                out.append(self._read(p))
        return out

    def _read(self, path: Path) -> pa.Table:
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as exc:
            raise BatchError(f"{path}: not a results table spinfit can read ({exc})") from None
        meta = (table.schema.metadata or {}).get(META_KEY)
        if meta is None:
            raise BatchError(f"{path}: not a spinfit batch's results (no spinfit metadata); "
                             "write to another file")
        theirs = json.loads(meta)
        if theirs != self.identity:
            diff = differences(theirs, self.identity)
            raise BatchError(f"{self.path} holds results of `spinfit batch {theirs.get('command')}` with other "
                             f"options ({', '.join(diff)} differ): write to another file, or delete it to start over")
        return table

    def done(self, retry_errors: bool = False) -> set[str]:
        """The tasks that have rows (without those whose row is an error, with ``retry_errors``)."""
        keys: dict[str, bool] = {}
        for table in self.tables():
            if "task" not in table.column_names:
                continue                        # an empty table: nothing done
            for key, error in zip(table.column("task").to_pylist(), table.column("error").to_pylist()):
                keys[key] = error is not None
        return {k for k, bad in keys.items() if not (retry_errors and bad)}

    # --- rows coming in
    def add(self, rows: list[dict]) -> None:
        """Keep a finished task's rows; on disk within :data:`FLUSH_SECONDS`."""
        self.buffer.extend(rows)
        self.count += 1
        if time.monotonic() - self.flushed >= FLUSH_SECONDS:
            self.flush()

    def flush(self) -> None:
        """Write the rows kept so far as one part."""
        self.flushed = time.monotonic()
        if not self.buffer:
            return
        self.parts.mkdir(exist_ok=True)
        table = self._table(self.buffer)
        name = f"part-{time.time_ns():020d}-{os.getpid()}.parquet"
        tmp = self.parts / f".{name}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.parts / name)
        self.written += len(self.buffer)
        self.buffer = []

    def _table(self, rows: list[dict]) -> pa.Table:
        # every row's columns (Table.from_pylist would take the first row's alone)
        names = list(dict.fromkeys(k for r in rows for k in r))
        table = pa.table({k: [r.get(k) for r in rows] for k in names})
        return table.replace_schema_metadata({META_KEY: json.dumps(self.identity).encode()})

    def merge(self) -> pa.Table:
        """Write the table and every part as ``RESULTS.parquet``, remove the parts; returns the table."""
        self.flush()
        tables = self.tables()
        if not tables:
            table = self._table([])
        else:
            table = latest(pa.concat_tables(tables, promote_options="default"))
            if table.num_rows and "task" in table.column_names:
                table = table.sort_by([("task", "ascending"), ("row", "ascending")])
            table = table.replace_schema_metadata({META_KEY: json.dumps(self.identity).encode()})
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)
        if self.parts.is_dir():
            for p in self.parts.glob("part-*.parquet"):
                p.unlink()
            try:
                self.parts.rmdir()
            except OSError:
                pass                           # something else is in there: leave it
        return table


def differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """The keys (dotted into nested objects) whose values differ."""
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k), b.get(k)
        if isinstance(x, dict) and isinstance(y, dict):
            out += differences(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append(f"{prefix}{k}")
    return out


def latest(table: pa.Table) -> pa.Table:
    """Each task's rows from the last run that computed it, each ``row`` once."""
    if table.num_rows == 0 or "task" not in table.column_names:
        return table
    tasks = table.column("task").to_pylist()
    runs = table.column("run").to_pylist()
    rows = table.column("row").to_pylist()
    last = {}
    for key, run in zip(tasks, runs):
        last[key] = run                        # tables come oldest first
    keep, seen = [], set()
    for i, (key, run, row) in enumerate(zip(tasks, runs, rows)):
        if run == last[key] and (key, row) not in seen:
            seen.add((key, row))
            keep.append(i)
    return table.take(keep) if len(keep) < table.num_rows else table


def read_results(path) -> pa.Table:
    """A batch's results table, with one line naming the problem if it is not one."""
    path = Path(path)
    if not path.exists():
        parts = Path(f"{path}.parts")
        hint = f" (its run was stopped before the end: rerun it to merge {parts})" if parts.is_dir() else ""
        raise BatchError(f"{path}: no such results file{hint}")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise BatchError(f"{path}: not a Parquet table ({exc})") from None
    if META_KEY not in (table.schema.metadata or {}):
        raise BatchError(f"{path}: not a spinfit batch's results (no spinfit metadata)")
    return table


def identity_of(table: pa.Table) -> dict:
    """The command and options a results table was computed with."""
    return json.loads(table.schema.metadata[META_KEY])


__all__ = ["ResultStore", "read_results", "identity_of", "latest", "FLUSH_SECONDS"]
