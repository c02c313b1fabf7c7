"""One batch from start to end: what is done already, the cluster, the tasks, the merged table."""

from __future__ import annotations

import os

from ..console import say_line
from .cluster import connect, threads
from .runner import Outcome, run_tasks
from .store import ResultStore


def run_batch(tasks: list, identity: dict, output, *, scheduler: str | None = None, workers: int | None = None,
              retry_errors: bool = False, what: str = "batch") -> Outcome:
    """Compute the tasks that ``output`` does not hold yet and merge their rows into it.

    Parameters
    ----------
    tasks : list
        :class:`~service.batch.tasks.RecordingTask` or :class:`~service.batch.tasks.FlightTask`.
    identity : dict
        The command and options that decide the rows (:mod:`.plan`).
    output : str or Path
        The results file (Parquet).
    scheduler : str, optional
        An existing cluster's scheduler, ``tcp://HOST:PORT``; default a local cluster.
    workers : int, optional
        The local cluster's worker processes (default one per core).
    retry_errors : bool
        Compute again the tasks whose row is an error.
    what : str
        The progress bar's label.

    Returns
    -------
    Outcome
        Raises ``KeyboardInterrupt`` after merging what came back, when interrupted.
    """
    store = ResultStore(output, identity)
    done = store.done(retry_errors)
    todo = [t for t in tasks if t.key not in done]
    outcome = Outcome(total=len(tasks), skipped=len(tasks) - len(todo))
    if outcome.skipped:
        say_line(f"{output}: {outcome.skipped} of {len(tasks)} tasks done already; {len(todo)} to compute")
    if todo:
        with connect(scheduler, workers) as client:
            where = scheduler or f"a local cluster of {threads(client)} worker processes"
            say_line(f"{len(todo)} tasks on {where}; Dask dashboard: {client.dashboard_link}")
            try:
                run_tasks(client, todo, store, outcome, what)
            except KeyboardInterrupt:
                outcome.rows = store.merge().num_rows
                say_line(f"interrupted: {outcome.computed} of {len(todo)} tasks computed by this run, "
                         f"{outcome.rows} rows in {output}; run the same command again to compute the rest")
                raise
    table = store.merge()
    outcome.rows = table.num_rows
    if table.num_rows:
        outcome.errors = len({k for k, e in zip(table.column("task").to_pylist(), table.column("error").to_pylist())
                              if e is not None})
    return outcome


def output_is_not_an_input(output, inputs) -> None:
    """Refuse ``-o`` naming one of the inputs (it would be overwritten)."""
    from .errors import BatchError
    out = os.path.realpath(output)
    for path in inputs:
        if os.path.realpath(path) == out:
            raise BatchError(f"-o {output} is one of the inputs: give the results another file")


__all__ = ["run_batch", "output_is_not_an_input"]
