"""Errors of the format layer."""

from estimator.errors import SpinfitError


class RecordingError(SpinfitError, ValueError):
    """A recording that cannot be read or written as asked."""


class FrameError(SpinfitError, ValueError):
    """A serial frame that cannot be encoded."""
