"""Batches on Dask: many recordings, or a sweep of simulated flights, as one Parquet table.

:mod:`.plan` turns options into tasks, :mod:`.tasks` is what a worker computes, :mod:`.cluster`
connects to a local or existing ``dask.distributed`` cluster, :mod:`.runner` streams the tasks
through it, :mod:`.store` keeps the rows on disk and resumes, :mod:`.report` reads them back.
The estimator stays pure computation: nothing under ``estimator/`` knows of Dask.
"""

from .errors import BatchError
from .execute import run_batch
from .runner import Outcome
from .store import ResultStore, read_results

__all__ = ["BatchError", "run_batch", "Outcome", "ResultStore", "read_results"]
