"""What a long diagnosis is doing, told to a callback (the estimator itself prints nothing)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Progress:
    """One unit of a diagnosis done, for a progress bar.

    A ``progress`` callback of :func:`estimator.diagnose` or :func:`estimator.auto`
    receives one after each unit of work.  An exception it raises stops the
    work and propagates to the caller (a service cancels a diagnosis so).

    Attributes
    ----------
    task : str
        ``"screen"`` (the score test of a candidate), ``"refit"`` (a candidate's
        refit), ``"afresh"`` (a candidate fitted from the measured frequency, where the fit
        missed the oscillation: :mod:`estimator.diagnosis.afresh`) or ``"step"`` (a model of
        :func:`estimator.auto` diagnosed).
    done : int
        Units of the task done so far, this one included.
    total : int
        Units the task has.
    item : str
        What was just done: the candidate effect, or the model's effects.
    step : int or None
        The :func:`estimator.auto` step it belongs to (0 for the starting model).

    Examples
    --------
    >>> from estimator import Model, Progress, diagnose
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> data = read_recording(bundled("table1_noisy.mcap")).flight_data()
    >>> seen = []
    >>> d = diagnose(Model(["trim"]), data, candidates=["gyro_dynamics", "gyro_bias"], progress=seen.append)
    >>> [(p.task, p.done, p.total, p.item) for p in seen]
    [('screen', 1, 2, 'gyro_dynamics'), ('screen', 2, 2, 'gyro_bias'), ('refit', 1, 2, 'gyro_dynamics'), ('refit', 2, 2, 'gyro_bias')]
    >>> print(Progress("refit", 1, 2, "gyro_dynamics"))
    refit 1 of 2: gyro_dynamics
    """

    task: str
    done: int
    total: int
    item: str
    step: int | None = None

    def __str__(self):
        where = "" if self.step is None else f"step {self.step}: "
        return f"{where}{self.task} {self.done} of {self.total}: {self.item}"
