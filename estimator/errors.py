"""Error hierarchy: each class also inherits the builtin it resembles."""


class SpinfitError(Exception):
    """Base class of every error spinfit raises on purpose."""


class ParameterError(SpinfitError, ValueError):
    """A parameter name, value or status that cannot be used."""


class ModelError(SpinfitError, ValueError):
    """An effect or model composition that cannot be built."""


class DataError(SpinfitError, ValueError):
    """Measurements or flight conditions unfit for a fit or a simulation."""


class FitError(SpinfitError, RuntimeError):
    """A fit that could not be carried out."""
