"""Candidates fitted afresh where the current fit has missed the measured oscillation.

A model that lacks an offset can fit a real log better with a wrong stiffness than with the
right one: on a spinning vehicle, the slow body-axis mode parked near zero frequency imitates
a steady rate offset, and the fast mode takes whatever frequency serves that best.  The fit
then has no mode at the rates' dominant oscillation
(:func:`~estimator.fitting.checks.missed_oscillation`).  Every candidate's refit starts from
that solution, and the score test is linearised there, so the offset that would free the
stiffness looks useless: the collapsed mode already does its work.

So where the current fit missed the oscillation, each candidate is also fitted from the
frequency start (:func:`~estimator.fitting.start.frequency_guess`: ``Cma`` from the
measured frequency, the state at rest, the damping at its default), and the fit with the
higher likelihood is the candidate's, whether the screen passed it or not.  It costs one more
fit a candidate, and only in that case.  The candidates whose refits are the long ones
(:func:`~estimator.diagnosis.candidates.long_refit`) are left as they are: one that makes the
model nonlinear (the cubic stiffness), and an instrument's dynamics or a delay.  From a
cold start their fits cost tens of the others' (a delay's 10-20 s on 200 samples), and they lag
the response the model has: neither imitates an offset.
"""

from __future__ import annotations

import time
from concurrent.futures import Executor
from concurrent.futures import TimeoutError as FuturesTimeout
from dataclasses import replace

from ..data import FlightData
from ..errors import SpinfitError
from ..fitting.checks import better_fit, missed_oscillation
from ..fitting.output_error import parameters_for
from ..fitting.result import FitResult
from ..fitting.start import frequency_guess
from ..model.model import Model
from ..threads import single_blas_thread
from .candidates import TIME_CUT, Candidate, fit_candidate, long_refit, ranked, scored, untried
from .progress import Progress

@single_blas_thread
def fresh_fit(model: Model, data: FlightData, base: FitResult, effect: str,
              rival: FitResult | None = None) -> FitResult | None:
    """``model`` with ``effect`` fitted from the frequency start, as a candidate's refit is
    fitted (Gauss-Newton steps first, no coloured covariance).

    The start is :func:`frequency_guess` for the free values (those the user gave too: this start
    is only an alternative to the warm refit, kept where it fits better) and the current fit's
    values for the others.  A short fit at the current fit's noise levels comes first, then the
    fit to convergence where it beats ``rival`` (the candidate's warm refit).  None where it
    cannot be fitted, does not converge, or does not beat ``rival``.
    """
    bigger = model.with_effect(effect)
    params = parameters_for(bigger, base.parameters)
    guess = {k: v for k, v in frequency_guess(data, params).items() if k in params.free_names}
    if "Cma" not in guess:
        return None
    sigma = [c.sigma for c in base.channels.values()]
    try:
        short = fit_candidate(bigger, data, params.with_values(params.clipped(guess)), sigma, max_passes=1,
                              max_evaluations=25, tol=1e-7)
        if not short.converged or (rival is not None and better_fit(rival, short) is rival):
            return None
        r = fit_candidate(bigger, data, short.parameters, [c.sigma for c in short.channels.values()],
                          after=short, max_passes=3, max_evaluations=100, tol=1e-7)
    except SpinfitError:
        return None
    return r if r.converged and (rival is None or better_fit(rival, r) is r) else None


def afresh(model: Model, data: FlightData, base: FitResult, cands: tuple[Candidate, ...],
           fast_omega: float, executor: Executor | None = None, deadline: float | None = None,
           progress=None, step: int | None = None) -> tuple[Candidate, ...]:
    """``cands`` as :func:`~estimator.diagnosis.candidates.rank` gave them, each replaced by its
    fit from the frequency start where that fit has the higher likelihood (than its refit, or
    than the current fit where the screen turned it away), then ranked again;
    unchanged where ``base`` has a mode at the measured oscillation.

    Candidates left untried by a budget or a time limit stay untried; those whose fit from the
    frequency start is not done by ``deadline`` (``time.monotonic()``) become untried, with the
    error :data:`~estimator.diagnosis.candidates.TIME_CUT`.  ``executor`` runs the fits (a
    process pool runs them in parallel); the result does not depend on it.  ``progress`` is
    called with a :class:`~estimator.diagnosis.progress.Progress` (task ``"afresh"``) after each
    fit, ``step`` the :func:`estimator.auto` step it belongs to.
    """
    if not missed_oscillation(base, data):
        return cands
    todo = [c for c in cands if not untried(c) and not long_refit(model, c.effect)]
    jobs = [(model, data, base, c.effect, c.result or base) for c in todo]
    fresh: dict = {}
    if executor is None:
        for c, job in zip(todo, jobs):
            if deadline is not None and time.monotonic() > deadline:
                break
            fresh[c.effect] = fresh_fit(*job)
            if progress is not None:
                progress(Progress("afresh", len(fresh), len(todo), c.effect, step))
    else:
        futures = [executor.submit(fresh_fit, *job) for job in jobs]
        try:
            for c, f in zip(todo, futures):
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                fresh[c.effect] = f.result(timeout=left)
                if progress is not None:
                    progress(Progress("afresh", len(fresh), len(todo), c.effect, step))
        except FuturesTimeout:
            pass
        finally:
            for f in futures:
                f.cancel()
    again = {}
    for c in todo:
        if c.effect not in fresh:
            again[c.effect] = replace(c, result=None, significant=False, error=TIME_CUT)
            continue
        if fresh[c.effect] is not None:
            again[c.effect] = scored(base, fresh[c.effect], c.effect, fast_omega, c.screen)
    return ranked([again.get(c.effect, c) for c in cands])
