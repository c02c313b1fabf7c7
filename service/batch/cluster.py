"""The Dask cluster a batch runs on: a local one by default, or an existing one at ``--scheduler``.

The local cluster has one single-threaded worker process per core this process may use
(``--workers`` to choose): the estimator is numpy on small matrices, one task at a time
per process.  Its workers ignore Ctrl-C (:func:`deaf_to_ctrl_c`): this process handles it.  Before any task is sent, every worker is asked which spinfit it runs; a
worker that cannot import spinfit, or runs another version, stops the batch with one line.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import warnings
from contextlib import contextmanager

from ..options import cores
from .errors import BatchError
from .tasks import versions

WORKER_WAIT = 30.0
"""Seconds to wait for an existing cluster's first worker."""


@contextmanager
def connect(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client``: to the scheduler at ``scheduler``, or to a local cluster of
    ``workers`` processes (default :func:`service.options.cores`) started here and stopped on leaving."""
    from distributed import Client, LocalCluster
    local = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise BatchError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    else:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")       # the workers inherit it
        with warnings.catch_warnings(), deaf_to_ctrl_c():
            warnings.filterwarnings("ignore", message="Port .* is already in use")    # another port is taken
            # the workers' own logs silenced up to CRITICAL: a task's error comes back as its row, a
            # lost worker as the client's error, and what is left are complaints of a worker whose
            # scheduler stopped first (an interrupted run on a busy machine: a heartbeat traceback)
            local = LocalCluster(n_workers=workers or cores(), threads_per_worker=1, processes=True,
                                 silence_logs=logging.CRITICAL, dashboard_address=":8787")
        client = Client(local)
    try:
        check_workers(client, scheduler)
        yield client
    finally:
        client.close()
        if local is not None:
            local.close()


@contextmanager
def deaf_to_ctrl_c():
    """SIGINT ignored while the local cluster's worker processes start, so that they inherit it
    ignored: Ctrl-C on a terminal goes to every process of the foreground group, and the workers
    must leave the interruption to this process, which stops them in order (a worker restarted
    later by its nanny does not inherit it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def check_workers(client, scheduler: str | None) -> None:
    """Every worker runs the spinfit this process runs (module docstring)."""
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT)
    except TimeoutError:
        raise BatchError(f"--scheduler {scheduler}: no worker joined in {WORKER_WAIT:g} s "
                         "(start some with: dask worker SCHEDULER_ADDRESS)") from None
    try:
        theirs = client.run(versions)
    except Exception as exc:             # whatever the worker failed with: it cannot run spinfit
        raise BatchError(f"the workers cannot run spinfit ({type(exc).__name__}: {exc}); install this "
                         "spinfit on every worker (docs/batch.md)") from None
    mine = versions()["spinfit"]
    other = sorted(f"{addr} ({v['spinfit']})" for addr, v in theirs.items() if v["spinfit"] != mine)
    if other:
        raise BatchError(f"workers run another spinfit than this one ({mine}): {', '.join(other)}")


def threads(client) -> int:
    """The cluster's worker threads: tasks it runs at once."""
    return max(1, sum(client.nthreads().values()))


__all__ = ["connect", "check_workers", "threads", "WORKER_WAIT"]
