"""Running a batch: the tasks not done yet, on the cluster, their rows stored as they finish.

A bounded number of tasks is in flight at a time (:data:`IN_FLIGHT` per worker thread):
enough to keep every worker busy, few enough that the bytes of recordings sent with
``--send`` and the tasks cancelled on Ctrl-C stay few.  Each finished task's rows go to
the :class:`~service.batch.store.ResultStore` at once; a task whose worker died becomes
its error row.  On Ctrl-C the tasks that came back are kept, those still computing are
cancelled (a rerun computes them), the rows are merged into the results file, and the
interruption goes on up (the command exits 130).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from .cluster import threads
from .store import ResultStore
from .tasks import failed, perform

IN_FLIGHT = 2
"""Tasks in flight per worker thread."""


@dataclass
class Outcome:
    """What a run of a batch did.

    Attributes
    ----------
    total : int
        Tasks in the batch.
    skipped : int
        Done by an earlier run.
    computed : int
        Tasks computed by this run (their rows written).
    failed : int
        Of those, tasks that ended in an error row.
    rows : int
        Rows in the results file now.
    errors : int
        Tasks with an error row in the results file now.
    """

    total: int
    skipped: int
    computed: int = 0
    failed: int = 0
    rows: int = 0
    errors: int = 0


class Bar:
    """A ``tqdm`` bar of the tasks on stderr, shown only when stderr is a terminal."""

    def __init__(self, total: int, what: str):
        from tqdm import tqdm
        tqdm.monitor_interval = 0
        self.bar = tqdm(total=total, file=sys.stderr, disable=None, leave=False, dynamic_ncols=True,
                        unit="task", desc=what)

    def done(self, errors: int) -> None:
        if errors:
            self.bar.set_postfix_str(f"{errors} failed", refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def run_tasks(client, tasks: list, store: ResultStore, outcome: Outcome, what: str) -> Outcome:
    """Compute ``tasks`` on ``client``'s cluster into ``store`` (module docstring); ``outcome`` is
    kept up to date, so that it holds what was done when an interruption comes through."""
    from distributed import as_completed
    limit = IN_FLIGHT * threads(client)
    queue = iter(tasks)
    flying: dict = {}
    done = as_completed()

    def submit() -> None:
        task = next(queue, None)
        if task is not None:
            future = client.submit(perform, task, pure=False, retries=0)
            flying[future] = task
            done.add(future)

    def record(future) -> None:
        task = flying.pop(future)
        try:
            rows = future.result()
        except Exception as exc:               # the worker died, or the task could not travel
            rows = failed(task, f"{type(exc).__name__}: {exc}")
        store.add(rows)
        outcome.computed += 1
        outcome.failed += any(r.get("error") for r in rows)
        bar.done(outcome.failed)

    bar = Bar(len(tasks), what)
    try:
        for _ in range(limit):
            submit()
        for future in done:
            record(future)
            submit()
    except KeyboardInterrupt:
        for future in [f for f in flying if f.status == "finished"]:    # back already: kept
            record(future)
        raise
    finally:
        bar.close()
        if flying:
            client.cancel(list(flying))
    return outcome


__all__ = ["run_tasks", "Outcome", "Bar", "IN_FLIGHT"]
