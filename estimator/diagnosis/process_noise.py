"""The diagnosis by the filter-error likelihood: is the misfit process noise or a missing effect?

Output error takes the whole misfit for sensor noise, so on a flight pushed around by
turbulence an effect that soaks up part of the gusts' response can look significant. With
``diagnose(..., method="filter-error")`` two more questions are asked, both of the
filter-error likelihood (:mod:`estimator.fitting.filter_error`), whose cost ``J`` is the
negative log-likelihood of the innovations::

    process noise:  LR = 2 (J_0 - J),     dBIC = -LR + k log(4 N)
    a candidate:    LR = 2 (J - J_c),     dBIC = -LR + k_c log(4 N)

``J_0`` is the current model without process noise (its output-error solution, each
channel's measurement variance at its mean squared residual: ``J_0 = 2 N + N sum_c log
rms_c``), ``J`` the same model by filter error, ``k`` the process-noise parameters estimated
(2 for the gusts, 1 for the moment disturbance); ``J_c`` the model with the candidate, by
filter error from the candidate's output-error refit, and ``k_c`` the effect's parameters.
The innovations of a filter that fits are white, so every one of the ``4 N`` values counts.
Significant, as in output error: ``dBIC < -10``, converged, no parameter of the effect at a
bound.

Only the candidates output error finds significant are refitted by filter error (each costs
a filter-error fit): an effect output error misses is not looked for again.

When process noise is significant and no candidate is, the misfit looks like process noise:
residuals that the model's own dynamics shape, which the filter's innovations show by being
far whiter (more independent samples) than output error's residuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..data import CHANNELS, FlightData
from ..errors import SpinfitError
from ..fitting.filter_error import PROCESS_NOISE_KINDS, fit_filter_error
from ..fitting.result import FitResult
from ..model import effects as catalog
from .candidates import SIGNIFICANT_BIC, Candidate
from .residuals import independent_samples

KIND_PARAMETERS = {"gusts": 2, "moment": 1}
"""Parameters each kind of process noise adds (the gusts' variance and correlation time; the
moment disturbance's intensity)."""

KIND_WORDS = {"gusts": "gusts on the angles of attack and sideslip", "moment": "a moment disturbance"}


@dataclass(frozen=True)
class FilterCandidate:
    """A candidate effect scored by the filter-error likelihood.

    Attributes
    ----------
    effect : str
    result : FitResult or None
        The model with the effect, by filter error (None if that fit failed; see ``error``).
    lr : float
        ``2 (J - J_c)``: twice the drop in the filter-error cost from adding the effect.
    dof : int
    delta_bic : float
    significant : bool
    error : str or None
    """

    effect: str
    result: FitResult | None
    lr: float
    dof: int
    delta_bic: float
    significant: bool
    error: str | None = None

    def to_dict(self) -> dict:
        return {"effect": self.effect, "lr": self.lr, "dof": self.dof, "delta_bic": self.delta_bic,
                "significant": self.significant, "error": self.error,
                "converged": None if self.result is None else self.result.converged}


@dataclass(frozen=True)
class ProcessNoiseCheck:
    """The filter-error view of a diagnosis (see module docstring).

    Attributes
    ----------
    result : FitResult
        The current model by filter error.
    process_noise : tuple of str
        The kinds of process noise estimated.
    lr, dof, delta_bic : float, int, float
        Process noise against none, on the current model.
    significant : bool
        Process noise explains part of the misfit.
    independence : dict
        Channel -> (independent samples over samples) of output error's residuals and of the
        filter's innovations.
    candidates : tuple of FilterCandidate
        Output error's significant candidates by the filter-error likelihood, the most
        significant first.

    Examples
    --------
    >>> import numpy as np
    >>> from estimator import FlightData, FlightHistory, Model, Vehicle, diagnose, simulate
    >>> vehicle = Vehicle(10.0, 0.5, 0.02, 0.1, 0.00785)
    >>> t = np.arange(600) * 1e-3
    >>> sim = simulate(vehicle, FlightHistory.constant(500.0, 1.0e5, 50.0),
    ...                {"Cza": -4.0, "Cma": -8.0, "Cmq": -20.0}, [], t, [2.0, 6.0, 3.0, -1.0],
    ...                noise={"q": 0.01, "r": 0.01, "ay": 0.1, "az": 0.1}, seed=3,
    ...                turbulence={"gust_sigma": 0.003, "gust_tau": 0.2})
    >>> data = FlightData(t, sim.y, sim.V, sim.qbar, sim.p, vehicle)
    >>> d = diagnose(Model([]), data, candidates=["accel_bias"], method="filter-error")
    >>> d.process_noise.significant, d.process_noise.looks_like_process_noise
    (True, True)
    """

    result: FitResult
    process_noise: tuple[str, ...]
    lr: float
    dof: int
    delta_bic: float
    significant: bool
    independence: dict
    candidates: tuple[FilterCandidate, ...]

    @property
    def best(self) -> FilterCandidate | None:
        """The most significant candidate by the filter-error likelihood, if any."""
        return next((c for c in self.candidates if c.significant), None)

    @property
    def looks_like_process_noise(self) -> bool:
        """Process noise explains the misfit and no candidate adds to it significantly."""
        return self.significant and self.best is None

    def sentence(self) -> str:
        """What the filter-error likelihood says, in one sentence (no final stop)."""
        kinds = " and ".join(KIND_WORDS[k] for k in self.process_noise)
        if not self.result.converged:
            return (f"the filter-error fit of the model, with {kinds} as process noise, did not converge "
                    f"({self.result.message}): the filter-error likelihood cannot weigh process noise against a "
                    "missing effect here")
        oe = np.mean([v[0] for v in self.independence.values()])
        fe = np.mean([v[1] for v in self.independence.values()])
        white = (f"the filter's innovations hold {fe:.0%} independent samples against {oe:.0%} in "
                 "output error's residuals")
        if self.best is not None:
            c = self.best
            return (f"by the filter-error likelihood, with {kinds} estimated as process noise, {c.effect} "
                    f"still explains it: {catalog.REGISTRY[c.effect].summary}; dBIC {c.delta_bic:.0f}")
        rejected = [c.effect for c in self.candidates]
        if self.significant:
            return ("the misfit looks like process noise, not a missing effect: the model's own dynamics "
                    f"driven by {kinds} explain it (filter error against none: dBIC {self.delta_bic:.0f}; "
                    f"{white})" + (f", and with them {', '.join(rejected)} no longer "
                                   f"{'improves' if len(rejected) == 1 else 'improve'} the likelihood "
                                   "significantly" if rejected else ""))
        return (f"process noise ({kinds}) does not explain the misfit (filter error against none: dBIC "
                f"{self.delta_bic:.0f})" + (f"; by the filter-error likelihood {', '.join(rejected)} "
                                            f"{'is' if len(rejected) == 1 else 'are'} not significant"
                                            if rejected else ""))

    def to_dict(self) -> dict:
        return {"process_noise": list(self.process_noise), "lr": self.lr, "dof": self.dof,
                "delta_bic": self.delta_bic, "significant": self.significant,
                "looks_like_process_noise": self.looks_like_process_noise,
                "independence": {c: {"output_error": a, "filter_error": b} for c, (a, b) in self.independence.items()},
                "candidates": [c.to_dict() for c in self.candidates], "fit": self.result.to_dict()}


def output_error_cost(result: FitResult) -> float:
    """``J_0``: the filter-error cost of an output-error fit without process noise, each channel's
    measurement variance at its mean squared residual (``2 N + N sum_c log rms_c``)."""
    n = result.residuals.shape[0]
    rms = np.array([max(c.rms, 1e-300) for c in result.channels.values()])
    return float(0.5 * n * rms.size + n * np.sum(np.log(rms)))


def _independence(result: FitResult) -> np.ndarray:
    e = result.residuals
    return np.array([independent_samples(e[:, c]) / e.shape[0] for c in range(e.shape[1])])


def check_process_noise(data: FlightData, result: FitResult, candidates: tuple[Candidate, ...],
                        process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS) -> ProcessNoiseCheck:
    """Score process noise and output error's significant ``candidates`` by the filter-error
    likelihood on the current model's output-error fit ``result`` (see module docstring).

    Raises
    ------
    FitError
        The current model cannot be fitted by filter error (nonlinear or delayed).
    """
    fe = fit_filter_error(result, data, process_noise=process_noise)
    n_values = 4 * data.n
    k = sum(KIND_PARAMETERS[kind] for kind in process_noise)
    lr = max(0.0, 2.0 * (output_error_cost(result) - fe.cost))
    dbic = -lr + k * math.log(n_values)
    scored = []
    for c in candidates:
        if not c.significant or c.result is None:
            continue
        try:
            r = fit_filter_error(c.result, data, process_noise=process_noise)
        except SpinfitError as exc:
            scored.append(FilterCandidate(c.effect, None, 0.0, c.dof, 0.0, False, str(exc)))
            continue
        lr_c = max(0.0, 2.0 * (fe.cost - r.cost))
        dbic_c = -lr_c + c.dof * math.log(n_values)
        names = {p.name for p in catalog.REGISTRY[c.effect].parameters}
        bound = any(w.startswith("at a bound: ") and names & set(w[len("at a bound: "):].split(", "))
                    for w in r.warnings)
        scored.append(FilterCandidate(c.effect, r, lr_c, c.dof, dbic_c,
                                      bool(dbic_c < SIGNIFICANT_BIC and r.converged and not bound)))
    scored.sort(key=lambda c: (not c.significant, c.delta_bic))
    independence = {ch: (float(a), float(b)) for ch, a, b in zip(CHANNELS, _independence(result), _independence(fe))}
    return ProcessNoiseCheck(fe, tuple(process_noise), lr, k, dbic, bool(dbic < SIGNIFICANT_BIC and fe.converged),
                             independence, tuple(scored))
