"""Error hierarchy: each class also inherits the builtin it resembles."""


class SpinfitError(Exception):
    """Base class of every error spinfit raises on purpose.

    Examples
    --------
    Every error spinfit raises on purpose is one, so a caller can tell them from bugs:

    >>> from estimator import Model, SpinfitError
    >>> try:
    ...     Model(["trimm"])
    ... except SpinfitError as exc:
    ...     print(type(exc).__name__)
    ModelError

    A message is one line: control characters a user's input put in it (a key holding a
    newline) are shown escaped.

    >>> print(SpinfitError("no parameter 'a\\nb'"))
    no parameter 'a\\nb'
    """

    def __init__(self, *args):
        if len(args) == 1 and isinstance(args[0], str):
            args = (_one_line(args[0]),)
        super().__init__(*args)


def _one_line(text: str) -> str:
    """``text`` with its control characters escaped (``\\n``, ``\\x1b``...)."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


class ParameterError(SpinfitError, ValueError):
    """A parameter name, value or status that cannot be used.

    Examples
    --------
    >>> from estimator import Model
    >>> Model().default_parameters().with_value("Cma", 1e9)
    Traceback (most recent call last):
    ...
    estimator.errors.ParameterError: Cma = 1e+09 is outside its bounds [-500, 100] (-)
    >>> isinstance(ValueError, type) and issubclass(__import__("estimator").ParameterError, ValueError)
    True
    """


class ModelError(SpinfitError, ValueError):
    """An effect or model composition that cannot be built.

    Examples
    --------
    >>> from estimator import Model
    >>> Model(["trim", "trim"])
    Traceback (most recent call last):
    ...
    estimator.errors.ModelError: effect listed twice in trim, trim
    """


class DataError(SpinfitError, ValueError):
    """Measurements or flight conditions unfit for a fit or a simulation.

    Examples
    --------
    >>> import numpy as np
    >>> from estimator import FlightData, Vehicle
    >>> FlightData(np.zeros(1), np.zeros((1, 4)), 800.0, 3.2e5, 0.0, Vehicle(5.0, 0.05, 0.005, 0.1, 0.00785))
    Traceback (most recent call last):
    ...
    estimator.errors.DataError: a fit needs at least 2 samples, got 1
    """


class FitError(SpinfitError, RuntimeError):
    """A fit that could not be carried out.

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("table1.mcap")).flight_data()
    >>> params = Model().default_parameters()
    >>> for name in params.free_names:
    ...     params = params.fixed(name)
    >>> fit(Model(), data, params)
    Traceback (most recent call last):
    ...
    estimator.errors.FitError: no free parameter to fit
    """
