"""The model-building loop: add the best significant effect, refit, until the model is adequate.

:func:`auto` diagnoses the model (:func:`.diagnose.diagnose`), adds the best
significant candidate (between equivalent ones, :func:`choose`), refits from
the candidate's own fit, and repeats until the residuals are at the noise
floor and no candidate is significant.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ..data import FlightData
from ..errors import SpinfitError
from ..fitting.checks import better_fit, missed_oscillation
from ..fitting.filter_error import PROCESS_NOISE_KINDS
from ..fitting.output_error import fit, parameters_for, refit
from ..model import effects as catalog
from ..model.effects.base import Stage
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..threads import single_blas_thread
from .candidates import TIME_CUT, Candidate, untried
from .progress import Progress
from .verdict import Diagnosis, diagnose


def choose(group) -> Candidate:
    """Which of equivalent candidates to add: the fewest parameters; between as many, one
    whose parameters enter the outputs linearly (an offset, a trim) before an instrument's
    dynamics or a delay, whose parameters shape the response; then the catalog's order."""
    order = {n: i for i, n in enumerate(catalog.names())}
    shaping = (Stage.DYNAMICS, Stage.DELAY)
    return min(group, key=lambda c: (c.dof, catalog.REGISTRY[c.effect].stage in shaping, order[c.effect]))


@dataclass(frozen=True)
class AutoStep:
    """One model of an :func:`auto` run.

    Attributes
    ----------
    effects : tuple of str
        The model's effects at this step.
    rms : dict
        Channel -> residual RMS of its fit.
    added : str or None
        The effect added to reach it (None for the starting model).
    equivalent_to : tuple of str
        Candidates the data could not tell apart from the one added.
    diagnosis : Diagnosis
        Its diagnosis (what the next step adds).
    stopped : str or None
        Why the run stopped here before the model was adequate.

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> data = rec.flight_data()
    >>> model = Model(["trim"])                     # the standard scheme: ideal sensors
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> result = fit(model, data, params)
    >>> from estimator import auto
    >>> first, second = auto(model, data, params, max_steps=1, candidates=["gyro_dynamics"])
    >>> second.effects, second.added
    (('trim', 'gyro_dynamics'), 'gyro_dynamics')
    >>> second.rms["q"] < 0.1 * first.rms["q"]            # the error falls
    True
    """

    effects: tuple[str, ...]
    rms: dict
    added: str | None
    equivalent_to: tuple[str, ...]
    diagnosis: Diagnosis
    stopped: str | None = None

    def to_dict(self) -> dict:
        return {"effects": list(self.effects), "rms": self.rms, "added": self.added,
                "equivalent_to": list(self.equivalent_to), "adequate": self.diagnosis.adequate,
                "stopped": self.stopped,
                "noise_floor": {c: ch.noise_floor for c, ch in self.diagnosis.analysis.channels.items()},
                "summary": self.diagnosis.summary}


@single_blas_thread
def auto(model: Model, data: FlightData, params: ParameterSet | None = None, *,
         max_steps: int = 6, on_step=None, max_refits: int | None = None,
         time_limit: float | None = None, candidates=None, progress=None,
         executor=None, method: str = "output-error",
         process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS) -> tuple[AutoStep, ...]:
    """Add the best significant effect and refit, until the model is adequate.

    Between equivalent explanations the one with fewer parameters is added;
    between as many, one whose parameters enter the outputs linearly (an
    offset, a trim) before an instrument's dynamics or a delay, the less
    flexible explanation; then the catalog's order.  The step says which
    others were equivalent.  The same data give the same sequence of models
    on any machine and under any load (unless ``time_limit`` cuts it).

    Parameters
    ----------
    model : Model
        The model to start from.
    data : FlightData
    params : ParameterSet, optional
        Its starting values and status (default: the model's defaults).
    max_steps : int
        Most effects to add.
    on_step : callable, optional
        Called with each :class:`AutoStep` as soon as it is known.
    max_refits : int, optional
        Most candidate refits over the whole run.  Once spent, the candidates
        not yet refitted are named as untried and the run stops at that step
        without adding anything on a partial ranking; the last step's
        ``stopped`` says why.
    time_limit : float, optional
        Seconds of wall time, as ``max_refits`` but counted by the clock (the
        result then depends on the machine and its load; ``stopped`` says the
        run was cut).
    candidates : iterable of str, optional
        The effects to try at every step (default: every catalog effect not in the model).
    progress : callable, optional
        Called with an :class:`~estimator.diagnosis.progress.Progress` after each screen,
        each refit and each step (``task`` ``"step"``); an exception it raises stops the run.
    executor : concurrent.futures.Executor, optional
        Runs the candidates' refits (a process pool runs them in parallel).
    method : {"output-error", "filter-error"}
        With ``"filter-error"`` each step's diagnosis judges the candidates by the filter-error
        likelihood too and stops where the misfit looks like process noise
        (:func:`~estimator.diagnosis.verdict.diagnose`); the models stay output-error fits.
    process_noise : tuple of str
        With ``"filter-error"``: the kinds of process noise estimated (both by default).

    Returns
    -------
    tuple of AutoStep
        The starting model's step, then one per effect added.

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> data = rec.flight_data()
    >>> model = Model(["trim"])                     # the standard scheme: ideal sensors
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> result = fit(model, data, params)
    >>> from estimator import auto
    >>> steps = auto(model, data, params, max_steps=1, candidates=["gyro_dynamics", "accel_bias"])
    >>> [(s.added, s.diagnosis.adequate) for s in steps]
    [(None, False), ('gyro_dynamics', False)]
    >>> steps[-1].stopped
    'the limit of 1 added effects was reached'
    >>> steps = auto(model, data, params, max_refits=1, candidates=["gyro_dynamics", "accel_bias"])
    >>> [s.added for s in steps], steps[-1].stopped
    ([None], 'the budget of 1 refits was spent before 1 of 2 candidates were refitted')
    """
    deadline = None if time_limit is None else time.monotonic() + time_limit
    result = fit(model, data, params)
    steps = []
    added, equivalents = None, ()
    spent = 0
    for k in range(max_steps + 1):
        left = None if max_refits is None else max_refits - spent
        remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
        d = diagnose(model, data, result=result, candidates=candidates, max_refits=left,
                     time_limit=remaining, progress=progress, executor=executor, step=k, method=method,
                     process_noise=process_noise)
        spent += sum(1 for c in d.candidates if c.refitted or (c.error is not None and not untried(c)))
        cut = [c for c in d.candidates if untried(c)]
        stopped = None
        if any(c.error == TIME_CUT for c in cut):
            stopped = (f"cut by the time limit of {time_limit:g} s before {len(cut)} of "
                       f"{len(d.candidates)} candidates were refitted")
        elif cut:
            stopped = (f"the budget of {max_refits} refits was spent before {len(cut)} of "
                       f"{len(d.candidates)} candidates were refitted")
        elif not d.adequate and d.best is not None and len(steps) >= max_steps:
            stopped = f"the limit of {max_steps} added effects was reached"
        step = AutoStep(model.effects, {c: s.rms for c, s in result.channels.items()}, added,
                        equivalents, d, stopped)
        steps.append(step)
        if on_step is not None:
            on_step(step)
        if progress is not None:
            progress(Progress("step", k + 1, max_steps + 1, str(model), k))
        best = d.best
        if d.adequate or best is None or stopped:
            break
        group = [best] + [c for c in d.candidates if c.effect in best.equivalent_to and c.result is not None]
        chosen = choose(group)
        added = chosen.effect
        equivalents = tuple(c.effect for c in group if c is not chosen)
        model = model.with_effect(chosen.effect)
        result = refit(chosen.result, data, model)
        if missed_oscillation(result, data):   # the warm path can keep a wrong minimum: start afresh too
            try:
                result = better_fit(result, fit(model, data, parameters_for(model, params)))
            except SpinfitError:
                pass
    return tuple(steps)
