"""The batch's own error."""

from estimator.errors import SpinfitError


class BatchError(SpinfitError, ValueError):
    """A batch that cannot run as asked: a results file of another batch, a cluster that cannot be
    reached or whose workers cannot run spinfit."""


__all__ = ["BatchError"]
