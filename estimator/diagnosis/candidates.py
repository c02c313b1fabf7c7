"""Which missing effect explains the misfit: screen every candidate, refit those that may.

Every catalog effect not in the model is first screened by a score test at
the current solution (:mod:`.screen`: one sensitivity evaluation, no refit).
Those that pass, and those the screen cannot judge, are fitted from the
current solution (warm start; several starts for the parameters that enter
nonlinearly, placed relative to the vehicle's fast mode), in parallel where
an executor is given, and scored by maximum likelihood with the noise
variances estimated per channel::

    -2 log L = N sum_c log R_c + const
    LR       = sum_c N_eff,c log(R_c,before / R_c,after)    ~ chi2(k) if the effect is absent
    dBIC     = -LR + k log(sum_c N_eff,c)
    explained = sum_c N log(R_c,before / R_c,after)

with ``N`` counted per channel as the independent samples of the residuals
after adding the effect (``N_eff``: about ``N`` for white residuals, far
fewer when vibration or turbulence colours them, which would otherwise make
every candidate look significant).  A candidate is significant when
``dBIC < -10`` (very strong evidence, Kass and Raftery 1995), it converged,
none of its parameters ended at a physical bound, the data identify at
least one of them and its values make physical sense (an instrument no slower
than half the fast mode: :meth:`~estimator.model.effects.base.Effect.implausible`).
A candidate the screen turns away is not significant, and its figures are the
screen's.  The significant candidates come first, then the others, each
ranked by how much of the misfit they explain (``explained``, every sample
counted: one that removes most of a large misfit but leaves structure
behind, which makes its ``N_eff`` small, outranks one that removes a small
misfit completely); ties fall to fewer parameters, then the catalog's order.
Two significant candidates are equivalent when their fitted predictions
explain the measurements equally well: their likelihood-ratio statistics
differ by less than 10, whatever their number of parameters.  Nothing here
knows which effects ought to look alike: equivalence is measured on what
each prediction achieves.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import TimeoutError as FuturesTimeout
from concurrent.futures import as_completed
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from ..data import FlightData
from ..errors import SpinfitError
from ..fitting import solver
from ..fitting.output_error import parameters_for
from ..fitting.result import FitResult
from ..model import effects as catalog
from ..model.effects.base import Stage
from ..model.model import Model
from ..threads import single_blas_thread
from .progress import Progress
from .residuals import independent_samples
from .screen import Screen, base_sensitivities, poorly_determined, screen, weighted_cost

SIGNIFICANT_BIC = -10.0
EQUIVALENT_LR = 10.0


@dataclass(frozen=True)
class Candidate:
    """One effect tried on top of the current model.

    Attributes
    ----------
    effect : str
    result : FitResult or None
        The refit (None if it failed; see ``error``).
    lr : float
        Likelihood-ratio statistic against the current model (twice the drop
        in the negative log-likelihood, :attr:`delta_cost`), each channel
        counted by its independent residual samples.
    explained : float
        The same statistic with every sample counted: how much of the misfit
        the effect removes (the ranking of significant candidates).
    dof : int
        Parameters the effect adds.
    p_value : float
    delta_bic : float
    significant : bool
    equivalent_to : tuple of str
        Candidates whose predictions the data cannot tell apart from this one's.
    unidentified : tuple of str
        Parameters of the refit the data do not determine.
    at_bound : tuple of str
        Parameters of the effect that ended at a physical bound.
    n_eff : tuple of float
        Independent residual samples per channel after adding the effect.
    implausible : str or None
        Why the fitted values make no physical sense, if they do not.
    screen : Screen or None
        Its score test at the current solution (:mod:`estimator.diagnosis.screen`); where it
        was not refitted (``result`` None, no ``error``) the figures above are the screen's.
    error : str or None
        Why it has no refit: the refit failed, or a budget or time limit left it untried
        (the message then starts with "not tried").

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
    >>> from estimator import diagnose
    >>> best = diagnose(model, data, result=result, candidates=["gyro_dynamics"]).best
    >>> best.effect, best.significant, best.dof, best.delta_bic < -10
    ('gyro_dynamics', True, 2, True)
    >>> sorted(best.parameters)
    ['gyro_wn', 'gyro_zeta']
    """

    effect: str
    result: FitResult | None
    lr: float
    dof: int
    p_value: float
    delta_bic: float
    significant: bool
    equivalent_to: tuple[str, ...] = ()
    unidentified: tuple[str, ...] = ()
    at_bound: tuple[str, ...] = ()
    n_eff: tuple[float, ...] = ()
    error: str | None = None
    explained: float = 0.0
    implausible: str | None = None
    screen: Screen | None = None

    @property
    def refitted(self) -> bool:
        """The candidate was refitted (it passed the screen); otherwise its figures are the screen's."""
        return self.result is not None

    @property
    def delta_cost(self) -> float:
        """Drop in the negative log-likelihood (the ML cost) from adding the effect."""
        return 0.5 * self.lr

    @property
    def parameters(self) -> dict:
        if self.result is None:
            return {}
        names = catalog.REGISTRY[self.effect].parameters
        return {p.name: (self.result.value(p.name), self.result.sigma(p.name)) for p in names}

    @property
    def rms_after(self) -> dict:
        """Channel -> residual RMS after adding the effect: the refit's, else the screen's prediction."""
        if self.result is None:
            return {} if self.screen is None else dict(self.screen.rms_after)
        return {c: s.rms for c, s in self.result.channels.items()}

    def to_dict(self) -> dict:
        return {
            "effect": self.effect,
            "significant": self.significant,
            "delta_bic": self.delta_bic,
            "delta_cost": self.delta_cost,
            "lr": self.lr,
            "explained": self.explained,
            "dof": self.dof,
            "p_value": self.p_value,
            "parameters": {k: {"value": v, "sigma": s} for k, (v, s) in self.parameters.items()},
            "rms_after": self.rms_after,
            "equivalent_to": list(self.equivalent_to),
            "unidentified": list(self.unidentified),
            "at_bound": list(self.at_bound),
            "implausible": self.implausible,
            "n_eff": list(self.n_eff),
            "converged": None if self.result is None else self.result.converged,
            "refitted": self.refitted,
            "screen": None if self.screen is None else self.screen.to_dict(),
            "error": self.error,
        }


def unidentified(result: FitResult, names=None) -> tuple[str, ...]:
    """Free parameters the data do not determine.

    A parameter is not identified when its standard deviation is as large as
    its value and as large as a hundredth of its physical range (so that a
    value well determined to be near zero is not flagged), or when it is
    correlated with another beyond 0.999 and its standard deviation exceeds a
    tenth of its value: a scale factor hides in the lift slope (correlation
    0.9998, sigma a third of the value), while a lever arm correlated as
    strongly is still determined to 1%.
    """
    names = result.free_names if names is None else names
    corr = result.correlation
    free = result.free_names
    out = []
    for n in names:
        if n not in free:
            continue
        i = free.index(n)
        lo, hi = result.parameters[n].declaration.bounds
        others = [abs(corr[i, j]) for j in range(len(free)) if j != i]
        if poorly_determined(result.value(n), result.sigma(n), hi - lo, others):
            out.append(n)
    return tuple(out)


def nonlinear_starts(effect, fast_omega: float, lag_deg: float | None):
    """Starting values for an effect's parameters that enter nonlinearly.

    An instrument or a delay shows as a phase lag at the fast mode: a
    second-order instrument of damping 0.7 lags ``atan2(1.4 r, 1 - r^2)`` at
    ``r = omega / wn``, a delay ``omega tau``.  The measured lag places the
    first start; a spread of others follows in case the lag misleads.
    """
    cls = catalog.REGISTRY[effect]
    lag = None if lag_deg is None or lag_deg >= -0.5 else np.radians(-lag_deg)
    if cls.stage == Stage.DYNAMICS:
        lo, hi = cls.parameters[0].bounds
        ratios = [4.0, 1.5]
        if lag is not None and lag < np.pi:
            # solve atan2(1.4 r, 1 - r^2) = lag for r
            r = np.linspace(1e-3, 20, 20000)
            phase = np.arctan2(1.4 * r, 1 - r * r)
            ratios = [1.0 / r[np.argmin(np.abs(phase - lag))]] + ratios
        return [{cls.wn: float(np.clip(k * fast_omega, lo * 1.01, hi * 0.99)), cls.zeta: 0.7}
                for k in ratios]
    if cls.stage == Stage.DELAY:
        hi = cls.parameters[0].bounds[1]
        taus = [0.05 / fast_omega] if lag is None else [lag / fast_omega, 0.05 / fast_omega]
        return [{cls.tau: float(min(t, 0.9 * hi))} for t in taus]
    return [{}]


def try_effect(model: Model, data: FlightData, base: FitResult, effect: str,
               fast_omega: float, lag_deg: float | None = None, max_passes: int = 3,
               start: Screen | None = None, states: np.ndarray | None = None) -> FitResult:
    """Refit with ``effect`` added, from the current solution (best of its starts).

    An effect whose parameters enter linearly, screened with a start
    (:attr:`~estimator.diagnosis.screen.Screen.start`, the linearised
    maximum-likelihood step), is fitted from that start by Gauss-Newton steps,
    the noise passes starting from the current fit's levels: the step is most
    of the way there.  An instrument's dynamics or a delay, whose
    parameters shape the response, gets several starts: the screen's step
    where it gives one, then those placed by the measured lag
    (:func:`nonlinear_starts`); each gets a short fit, in that order, until
    one converges to a cost no higher than its screen's linearised step
    predicts (:attr:`~estimator.diagnosis.screen.Screen.weighted_cost`, to
    :data:`SCREENED_COST`): it lies in the basin the step points to and the
    starts left are not tried.  The best is then
    fitted to convergence, the noise passes starting from the current fit's
    levels.  So does an effect whose start does not converge.  Every fit takes
    Gauss-Newton steps first (Levenberg-Marquardt damped where they overshoot, held
    at the bounds) and the trust region only where they fail.  A candidate is
    judged by its cost and its white sigmas: its fit leaves the coloured
    covariance out (``covariance_coloured`` all NaN), and the model the diagnosis
    adds is refitted in full.  ``states``: the current model's state history
    (:func:`~estimator.diagnosis.screen.base_sensitivities`), where the
    nonlinear path of an effect such as the cubic stiffness starts its iterations.
    """
    bigger = model.with_effect(effect)
    params = parameters_for(bigger, base.parameters)
    shaping = catalog.REGISTRY[effect].stage in (Stage.DYNAMICS, Stage.DELAY)
    if start is not None and start.start and not shaping:
        try:
            r = fit_candidate(bigger, data, params.with_values(params.clipped(start.start)),
                              [c.sigma for c in base.channels.values()], max_passes=max_passes + 1,
                              guess=states)
            if r.converged:
                return r
        except SpinfitError:
            pass
    sigma = [c.sigma for c in base.channels.values()]
    starts = nonlinear_starts(effect, fast_omega, lag_deg)
    if shaping and start is not None and start.start:
        starts = [start.start] + starts
    best = None
    for values in starts:
        try:
            p = params.with_values(params.clipped(values)) if values else params
            r = fit_candidate(bigger, data, p, sigma, max_passes=1,
                              max_evaluations=25 if len(starts) > 1 else 100, tol=1e-7, guess=states)
        except SpinfitError:
            continue
        if best is None or r.cost < best.cost:
            best = r
        if start is not None and _as_screened(base, best, start):
            break                               # the start the screen pointed to: no other needed
    if best is None:
        raise SpinfitError(f"the model with {effect} could not be fitted")
    return fit_candidate(bigger, data, best.parameters, [c.sigma for c in best.channels.values()], after=best,
                         max_passes=max_passes, max_evaluations=100, warnings=best.warnings, tol=1e-7,
                         guess=states)


def fit_candidate(bigger: Model, data: FlightData, params, sigma, *, after: FitResult | None = None,
                  **options) -> FitResult:
    """One fit of a candidate's model as the diagnosis fits them: Gauss-Newton steps first,
    damped and held at the bounds where they overshoot (``levenberg``), the noise passes from
    ``sigma``, and no coloured covariance (a candidate is judged by its cost and white sigmas).

    ``after``: the short fit this one continues, ``params`` its solution; its outputs and
    Jacobian where it ended serve the first step.  ``options`` go to
    :func:`~estimator.fitting.solver.solve`.
    """
    if after is not None and after.handoff is not None and after.handoff.jacobian.serves(data, params):
        options.update(known=after.handoff.jacobian, outputs=after.handoff.solution)
    return solver.solve(bigger, data, params, sigma=sigma, newton_first=True, levenberg=True, coloured=False,
                        **options)


SCREENED_COST = 0.25 * EQUIVALENT_LR
"""How far above the cost the score test's linearised step predicts a start's short fit may
end and still be taken as the basin the step points to (:func:`try_effect`): 2.5 units of
the cost, 5 of the likelihood-ratio statistic, half the difference at which two candidates
are told apart (:data:`EQUIVALENT_LR`).  The prediction is of first order: from the step
itself an instrument's fit ends 1.8 above it on the service's window of the long flight, at
the minimum every other start reaches too (``benchmarks/README.md``, section 6)."""


def _as_screened(base: FitResult, r: FitResult, s: Screen) -> bool:
    """A start's short fit converged to a cost, at the current fit's noise levels, no higher
    than the score test's linearised step predicts (:attr:`Screen.weighted_cost`, to
    :data:`SCREENED_COST`): it lies in the basin the step points to, or a better one, and the
    other starts are spared."""
    return bool(r.converged and weighted_cost(r.residuals, base) <= s.weighted_cost + SCREENED_COST)


NOT_TRIED = "not tried"
"""How the error of a candidate left unfitted by a budget or a time limit begins."""


def refits_spent(budget: int) -> str:
    """The error of a candidate left unfitted because the refit budget was spent."""
    return f"{NOT_TRIED}: the budget of {budget} refits was spent"


TIME_CUT = f"{NOT_TRIED}: cut by the time limit"
"""The error of a candidate left unfitted because the time limit ran out."""


def untried(candidate: "Candidate") -> bool:
    """The candidate was left unfitted by a refit budget or a time limit."""
    return candidate.error is not None and candidate.error.startswith(NOT_TRIED)


def rank(model: Model, data: FlightData, base: FitResult, fast_omega: float,
         effects=None, lags: dict | None = None, *, screening: bool = True, max_refits: int | None = None,
         deadline: float | None = None, progress=None, executor=None,
         step: int | None = None) -> tuple[Candidate, ...]:
    """Every candidate effect, best first: the significant ones by what they explain, then the
    others by what the refit, or the screen, says they explain.

    Every candidate is screened first (:mod:`.screen`, a score test at the current
    solution); those that pass are refitted (:func:`try_effect`), in the order of what the
    screen says they explain, most first.  With an ``executor`` and no ``max_refits`` (every
    candidate that passes is refitted, whatever the others' screens say) each refit is
    submitted as soon as its screen passes, the long ones (:func:`long_refit`) screened first,
    so that the workers refit while the screens go on; the results are the same.

    Parameters
    ----------
    model, data, base
        The current model, its data and its fit.
    fast_omega : float
        The vehicle's fast body-axis mode (rad/s), to place starting values.
    effects : iterable of str, optional
        Candidates to try (default: every catalog effect not in the model).
    lags : dict, optional
        Instrument group -> phase (deg) of its measurements against the model
        at the fast mode, to start dynamics and delays from.
    screening : bool
        False refits every candidate, whatever its screen says (slower; the screen's
        figures are kept beside the refit's).
    max_refits : int, optional
        Most candidates to refit; those left are reported with the error
        :func:`refits_spent`.
    deadline : float, optional
        ``time.monotonic()`` after which no further candidate is screened or refitted; those
        left are reported with the error :data:`TIME_CUT`.
    progress : callable, optional
        Called with a :class:`~estimator.diagnosis.progress.Progress` after each screen and
        each refit.
    executor : concurrent.futures.Executor, optional
        Runs the refits (a process pool runs them in parallel); the results, and their order,
        are the same whatever order they finish in.
    step : int, optional
        The :func:`estimator.auto` step, for the progress reports.
    """
    names = catalog.names()
    effects = [e for e in (effects or names) if e not in model.effects]
    screens: dict[str, Screen | None] = {}
    errors: dict[str, str] = {}
    sens = base_sensitivities(model, data, base)
    current = replace(base, handoff=None)       # what a worker needs of the current fit

    def job(e):
        return (model, data, current, e, fast_omega, (lags or {}).get(catalog.REGISTRY[e].group), screens[e],
                sens.states)

    def passes(e):
        return e in screens and (not screening or screens[e] is None or screens[e].passed)

    # with workers and no budget every candidate that passes is refitted, whatever the others'
    # screens say: its refit starts as soon as its screen passes, the long ones screened first
    overlap = executor is not None and max_refits is None
    order = sorted(effects, key=lambda e: not long_refit(model, e)) if overlap else effects
    futures: dict = {}
    try:
        for k, e in enumerate(order):
            if deadline is not None and time.monotonic() > deadline:
                errors[e] = TIME_CUT
                continue
            try:
                screens[e] = screen(model, data, base, e, fast_omega, sens)
            except SpinfitError:
                screens[e] = None                   # no verdict from the screen: refit it
            if overlap and passes(e):
                futures[executor.submit(refit_job, *job(e))] = e
            if progress is not None:
                progress(Progress("screen", k + 1, len(effects), e, step))
        wanted = [e for e in effects if passes(e)]
        wanted.sort(key=lambda e: (screens[e] is not None, -(screens[e].explained if screens[e] else 0.0),
                                   names.index(e)))
        if max_refits is not None:
            for e in wanted[max_refits:]:
                errors[e] = refits_spent(max_refits)
            wanted = wanted[:max_refits]
        if overlap:
            results = _collect(futures, wanted, deadline, progress, step)
        else:
            results = _run([job(e) for e in wanted], wanted, executor, deadline, progress, step, model)
    finally:
        for f in futures:
            f.cancel()
    out = []
    for e in effects:
        cls = catalog.REGISTRY[e]
        k = len(cls.parameters)
        s = screens.get(e)
        if e in results and isinstance(results[e], FitResult):
            out.append(scored(base, results[e], e, fast_omega, s))
        elif e in results or e in errors:
            error = results[e] if e in results else errors[e]
            out.append(Candidate(e, None, 0.0, k, 1.0, float("inf"), False, error=error, screen=s))
        else:                                   # screened out: the screen's figures stand
            out.append(Candidate(e, None, s.lr, k, float(stats.chi2.sf(s.lr, k)), s.delta_bic, False,
                                 n_eff=s.n_eff, explained=s.explained, screen=s, unidentified=s.unidentified))
    return ranked(out)


def ranked(cands) -> tuple[Candidate, ...]:
    """``cands`` in the ranking's order (those with an error last, then the significant ones
    first, each by :func:`misfit_after`, then fewer parameters, then the catalog's order), the
    equivalent ones linked."""
    names = catalog.names()
    out = sorted(cands, key=lambda c: (c.error is not None, not c.significant, misfit_after(c), c.dof,
                                       names.index(c.effect)))
    return _with_equivalence(out)


def misfit_after(candidate: Candidate) -> float:
    """``sum_c log rms_c`` after adding the candidate: the ranking's key, the less the better.

    With the floors fixed it orders as the geometric mean of the channels' RMS over their
    floors does (the table's column), and as :attr:`Candidate.explained` does, reversed.
    """
    rms = candidate.rms_after
    return float(sum(math.log(max(v, 1e-300)) for v in rms.values())) if rms else float("inf")


def scored(base: FitResult, r: FitResult, effect: str, fast_omega: float, s: Screen | None) -> Candidate:
    """A refitted candidate, scored against the current fit."""
    cls = catalog.REGISTRY[effect]
    k = len(cls.parameters)
    n_eff = effective_samples(r)
    lr = likelihood_ratio(base, r, n_eff)
    dbic = -lr + k * math.log(max(n_eff.sum(), 2.0))
    names = [p.name for p in cls.parameters]
    bad = unidentified(r, names)
    at_bound = [n for n in names if _at_bound(r, n)]
    why = cls.implausible({n: r.value(n) for n in names}, fast_omega)
    sig = bool(dbic < SIGNIFICANT_BIC and r.converged and not at_bound and len(bad) < len(names)
               and why is None)
    explained = likelihood_ratio(base, r, np.full(n_eff.shape, float(r.residuals.shape[0])))
    return Candidate(effect, r, lr, k, float(stats.chi2.sf(lr, k)), dbic, sig, unidentified=bad,
                     at_bound=tuple(at_bound), n_eff=tuple(float(v) for v in n_eff), explained=explained,
                     implausible=why, screen=s)


@single_blas_thread
def refit_job(model: Model, data: FlightData, base: FitResult, effect: str, fast_omega: float,
              lag: float | None, start: Screen | None, states: np.ndarray | None = None):
    """One candidate's refit, as a worker process runs it: the fit, or its error's message."""
    try:
        return try_effect(model, data, base, effect, fast_omega, lag, start=start, states=states)
    except SpinfitError as exc:
        return str(exc)


def long_refit(model: Model, effect: str) -> bool:
    """The refit of ``effect`` is one of the long ones: an instrument's dynamics or a delay (several
    starts), or an effect that makes the model nonlinear (the nonlinear path's iterations)."""
    return (catalog.REGISTRY[effect].stage in (Stage.DYNAMICS, Stage.DELAY)
            or not model.with_effect(effect).linear)


def _run(jobs, wanted, executor, deadline, progress, step, model) -> dict:
    """Each job's fit or error message by effect; those cut by the deadline get :data:`TIME_CUT`."""
    done: dict = {}
    total = len(jobs)
    if executor is None:
        for job, e in zip(jobs, wanted):
            if deadline is not None and time.monotonic() > deadline:
                done[e] = TIME_CUT
                continue
            done[e] = refit_job(*job)
            if progress is not None:
                progress(Progress("refit", len(done), total, e, step))
        return done
    # the long refits go first, so that the workers finish together; the results do not depend
    # on the order
    order = sorted(range(len(jobs)), key=lambda i: not long_refit(model, wanted[i]))
    futures = {executor.submit(refit_job, *jobs[i]): wanted[i] for i in order}
    try:
        return _collect(futures, wanted, deadline, progress, step)
    finally:
        for f in futures:
            f.cancel()


def _collect(futures: dict, wanted, deadline, progress, step) -> dict:
    """The results of the refits submitted, ``futures`` (future -> effect), by effect, as they
    finish; those the deadline cuts get :data:`TIME_CUT`."""
    done: dict = {}
    total = len(futures)
    try:
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        for f in as_completed(futures, timeout=timeout):
            done[futures[f]] = f.result()
            if progress is not None:
                progress(Progress("refit", len(done), total, futures[f], step))
    except FuturesTimeout:
        for e in wanted:
            done.setdefault(e, TIME_CUT)
    return done


def effective_samples(result: FitResult) -> np.ndarray:
    """Per channel, the independent samples in the residuals of ``result``.

    ``N / (1 + 2 sum_k rho_k)`` over the lags where the residual
    autocorrelation is positive and not yet negligible: about ``N`` for white
    residuals, far fewer for vibration or turbulence.
    """
    e = result.residuals
    return np.array([independent_samples(e[:, c]) for c in range(e.shape[1])])


def likelihood_ratio(base: FitResult, bigger: FitResult, n_eff: np.ndarray) -> float:
    """``sum_c N_eff,c log(R_c,base / R_c,bigger)``: the LR statistic, each channel
    counted by its independent samples, so coloured residuals do not inflate it."""
    r0 = np.array([max(c.rms, 1e-300) ** 2 for c in base.channels.values()])
    r1 = np.array([max(c.rms, 1e-300) ** 2 for c in bigger.channels.values()])
    return max(0.0, float(np.sum(n_eff * np.log(r0 / r1))))


def _at_bound(result: FitResult, name: str) -> bool:
    lo, hi = result.parameters[name].declaration.bounds
    v = result.value(name)
    span = (hi - lo) if np.isfinite(hi - lo) else max(abs(v), 1.0)
    return bool(v - lo < 1e-6 * span or hi - v < 1e-6 * span)


def _with_equivalence(cands: list[Candidate]) -> tuple[Candidate, ...]:
    """Link significant candidates whose likelihoods differ by less than ``EQUIVALENT_LR``."""
    sig = [c for c in cands if c.significant]
    links: dict[str, list[str]] = {c.effect: [] for c in cands}
    for i, a in enumerate(sig):
        for b in sig[i + 1:]:
            if abs(a.lr - b.lr) < EQUIVALENT_LR:
                links[a.effect].append(b.effect)
                links[b.effect].append(a.effect)
    return tuple(replace(c, equivalent_to=tuple(links[c.effect])) for c in cands)
