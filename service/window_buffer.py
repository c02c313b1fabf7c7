"""Recent samples in time order, for the sliding-window worker.

A :class:`Series` holds one kind of sample (IMU or flight condition) in
growable arrays: appending is amortised O(1), trimming the old end is O(1),
and the worker copies a window out with two binary searches.  Not
thread-safe by itself: the worker holds its lock around every call.
"""

from __future__ import annotations

import numpy as np


class Series:
    """Samples ``(t, values)`` with strictly increasing ``t``.

    Parameters
    ----------
    width : int
        Values per sample.
    restart_after : float
        A time that goes back by more than this (s) starts the series over
        (a restarted sender); a smaller step back is rejected and counted.

    Attributes
    ----------
    received : int
        Samples offered.
    rejected : int
        Samples refused: a non-finite value, or a time not after the previous one.
    restarts : int
        Times the series started over.
    """

    def __init__(self, width: int, restart_after: float, capacity: int = 4096):
        self.width = width
        self.restart_after = restart_after
        self._t = np.empty(capacity)
        self._v = np.empty((capacity, width))
        self._lo = self._hi = 0
        self.received = self.rejected = self.restarts = 0
        self._version = 0             # counts the changes to the samples held
        self._median = (None, None)   # (version, value) of median_interval

    # -- queries --------------------------------------------------------------
    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def t(self) -> np.ndarray:
        """The times held (a view)."""
        return self._t[self._lo:self._hi]

    @property
    def values(self) -> np.ndarray:
        return self._v[self._lo:self._hi]

    @property
    def last_t(self) -> float | None:
        return float(self._t[self._hi - 1]) if self._hi > self._lo else None

    @property
    def first_t(self) -> float | None:
        return float(self._t[self._lo]) if self._hi > self._lo else None

    def between(self, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the samples with ``a <= t < b``."""
        t = self.t
        i, j = np.searchsorted(t, [a, b], side="left")
        return t[i:j].copy(), self.values[i:j].copy()

    def median_interval(self) -> float | None:
        """Median spacing of the newest 64 samples (s), or None; kept until the samples change."""
        if self._median[0] != self._version:
            t = self.t[-64:]
            self._median = (self._version, float(np.median(np.diff(t))) if t.size > 1 else None)
        return self._median[1]

    # -- changes --------------------------------------------------------------
    def clear(self) -> None:
        self._lo = self._hi = 0
        self._version += 1

    def extend(self, t: np.ndarray, values: np.ndarray) -> bool:
        """Append samples; returns True if the series started over.

        Samples must come in time order; those that do not are rejected one
        by one (the rest of the batch is kept), except a jump back by more
        than ``restart_after``, which clears the series first.
        """
        n = t.size
        if n == 0:
            return False
        self.received += n
        ok = np.all(np.isfinite(values), axis=1) & np.isfinite(t)
        last = self.last_t
        restarted = False
        if not (ok.all() and np.all(np.diff(t) > 0) and (last is None or t[0] > last)):
            keep = np.zeros(n, dtype=bool)
            for k in range(n):
                if not ok[k]:
                    continue
                if last is not None and t[k] <= last:
                    if last - t[k] <= self.restart_after:
                        continue
                    self.clear()
                    self.restarts += 1
                    restarted = True
                    keep[:k] = False
                last = t[k]
                keep[k] = True
            self.rejected += int(n - keep.sum())
            t, values = t[keep], values[keep]
        self._append(t, values)
        return restarted

    def trim_before(self, t: float, keep: int = 0) -> None:
        """Forget samples before ``t``, keeping ``keep`` more of them just before it."""
        i = int(np.searchsorted(self.t, t, side="left")) - keep
        if i > 0:
            self._lo += i
            self._version += 1

    def _append(self, t: np.ndarray, values: np.ndarray) -> None:
        n = t.size
        if n:
            self._version += 1
        if self._hi + n > self._t.size:
            size = self._hi - self._lo
            cap = self._t.size
            if size + n > cap // 2:
                cap = max(2 * cap, 2 * (size + n))
            new_t, new_v = np.empty(cap), np.empty((cap, self.width))
            new_t[:size] = self._t[self._lo:self._hi]
            new_v[:size] = self._v[self._lo:self._hi]
            self._t, self._v = new_t, new_v
            self._lo, self._hi = 0, size
        self._t[self._hi:self._hi + n] = t
        self._v[self._hi:self._hi + n] = values
        self._hi += n

    @property
    def capacity(self) -> int:
        return self._t.size
