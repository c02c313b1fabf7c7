"""Which missing effects could be significant: a score test at the current solution, no refit.

At the current fit the model with a candidate effect added, its parameters
where it is absent (:meth:`~estimator.model.effects.base.Effect.absent`),
predicts what the current model predicts.  The outputs' sensitivities to
every parameter there (one sensitivity evaluation for the candidate's own
parameters; the others are the current model's) give the linearised model
``y(theta0 + d) = y(theta0) + J d``.  Its maximum-likelihood step, with the
noise variances re-estimated per channel and every parameter inside its
bounds, predicts the residuals the refit would leave, ``e1 = e0 - J d``.
This is the Lagrange-multiplier (score) test: asymptotically the same
statistic as the refit's likelihood ratio, for the cost of one
sensitivity evaluation and a small linear least-squares problem.

The statistic is scored like the refit's (:mod:`.candidates`): each channel
counted by the independent samples of its predicted residuals, so coloured
residuals do not inflate it, then ``dBIC = -LR + k log(sum N_eff)``.  The
linearised step minimises the likelihood with every sample counted, and may
give up a little on channels of many independent samples for a large gain
on channels of few, where a refit can settle the other way; the screen
therefore counts only the channels the step improves, and errs on the side
of refitting.

The step is taken in the effect's local coordinates
(:meth:`~estimator.model.effects.base.Effect.chart`), kept inside their
bounds: an instrument's transfer function ``1 / (1 + b s + c s^2)`` with
``b, c >= 0`` (a lag, never a lead), a delay ``>= 0``.  In its own
parameters ``wn, zeta``, far from the motion, a linear step says nothing
useful about an instrument near it.  For an effect that makes the model
nonlinear, its own sensitivities come from differences of the outputs (the
nonlinear path's outputs are exact; its sensitivities to a nonlinear term
that vanishes are not).

A candidate passes the screen when its ``dBIC`` is below
:data:`PASS_BIC`, ten units short of significance, so that the linearisation
does not lose a candidate that the refit finds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from ..data import FlightData
from ..fitting.output_error import parameters_for
from ..fitting.result import FitResult
from ..model import effects as catalog
from ..model.model import Model
from ..prediction.outputs import Prediction
from ..prediction.paths import predict
from .residuals import independent_samples

PASS_BIC = 0.0
"""A candidate whose screened ``dBIC`` is below this is refitted (significance is below -10)."""

ML_PASSES = 5
"""Noise-variance passes of the linearised maximum-likelihood step."""


@dataclass(frozen=True)
class Screen:
    """The score test of one candidate effect at the current solution.

    Attributes
    ----------
    effect : str
    lr : float
        The predicted likelihood-ratio statistic, each improved channel counted by the
        independent samples of its predicted residuals.
    delta_bic : float
    explained : float
        The predicted statistic with every sample counted (both ways), as
        :attr:`estimator.diagnosis.candidates.Candidate.explained`.
    rms_after : dict
        Channel -> predicted residual RMS.
    n_eff : tuple of float
        Independent samples per channel of the predicted residuals.
    passed : bool
        ``delta_bic < PASS_BIC``: the candidate is worth a refit.
    start : dict
        Free parameter -> its value after the linearised step weighted by the current fit's
        noise levels (a refit's start), the effect's local coordinates mapped back to its
        parameters (:meth:`~estimator.model.effects.base.Effect.unchart`); empty where they
        map to none (an instrument's ``c = 0``).
    unidentified : tuple of str
        The effect's parameters the linearised information does not determine
        (:func:`poorly_determined`; judged only where ``start`` is given).
    weighted_cost : float
        ``0.5 sum (e / sigma)^2`` of the residuals after the linearised step weighted by the
        current fit's noise levels ``sigma`` (its RMS per channel): the cost a refit at those
        levels reaches in the basin the step points to, to first order.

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
    >>> from estimator.diagnosis.screen import base_sensitivities, screen
    >>> s = screen(model, data, result, "gyro_dynamics", 169.0, base_sensitivities(model, data, result))
    >>> s.passed, s.delta_bic < -10
    (True, True)
    >>> model = Model(["trim", "gyro_dynamics", "accel_dynamics"])     # the instruments modelled
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> for name, value in rec.instruments().items():
    ...     params = params.fixed(name, value)
    >>> good = fit(model, data, params)
    >>> s = screen(model, data, good, "gyro_bias", 169.0, base_sensitivities(model, data, good))
    >>> s.passed, round(s.delta_bic)                # nothing left for a bias to explain: no refit
    (False, 10)
    """

    effect: str
    lr: float
    delta_bic: float
    explained: float
    rms_after: dict
    n_eff: tuple[float, ...]
    passed: bool
    start: dict = field(default_factory=dict, repr=False)
    unidentified: tuple[str, ...] = ()
    weighted_cost: float = float("inf")

    def to_dict(self) -> dict:
        return {"lr": self.lr, "delta_bic": self.delta_bic, "explained": self.explained,
                "rms_after": self.rms_after, "n_eff": list(self.n_eff), "passed": self.passed}


def base_sensitivities(model: Model, data: FlightData, base: FitResult) -> Prediction:
    """The current model's outputs and sensitivities at its solution, shared by every screen.

    Parameters
    ----------
    model : Model
    data : FlightData
    base : FitResult
        The current fit.

    Returns
    -------
    Prediction
    """
    return predict(model, base.parameters, data, jacobian=True)


def screen(model: Model, data: FlightData, base: FitResult, effect: str, fast_omega: float,
           sensitivities: Prediction) -> Screen:
    """The score test of ``effect`` added to ``model`` at the solution ``base`` (module docstring).

    Parameters
    ----------
    model : Model
    data : FlightData
    base : FitResult
        The current fit.
    effect : str
        The candidate.
    fast_omega : float
        The vehicle's fast body-axis mode (rad/s), where an instrument counts as absent.
    sensitivities : Prediction
        :func:`base_sensitivities` of the current fit.

    Returns
    -------
    Screen
    """
    cls = catalog.REGISTRY[effect]
    bigger = model.with_effect(effect)
    absent = cls.absent(fast_omega)
    params = parameters_for(bigger, base.parameters).with_values(absent)
    names = params.free_names
    own = [n for n in names if n in absent]
    theta0 = params.vector()
    lo, hi = params.bounds()
    y0, J = _linearisation(model, bigger, data, base, params, own, sensitivities)
    e0 = data.y - y0
    lo, hi = lo - theta0, hi - theta0
    if len(own) == len(cls.parameters):       # step in the effect's local coordinates
        idx = [names.index(p.name) for p in cls.parameters]
        T = _chart_derivative(cls, {n: float(theta0[names.index(n)]) for n in absent})
        J[:, :, idx] = J[:, :, idx] @ np.linalg.inv(T)
        u0 = np.array(cls.chart({n: float(theta0[names.index(n)]) for n in absent}), dtype=float)
        blo, bhi = np.array(cls.chart_bounds(), dtype=float).T
        lo[idx], hi[idx] = blo - u0, bhi - u0
    e1, step, cov = _ml_step(e0, J, lo, hi, base)
    identity = len(own) < len(cls.parameters) or np.allclose(
        _chart_derivative(cls, {n: float(theta0[names.index(n)]) for n in absent}), np.eye(len(absent)))
    start = {n: float(theta0[i] + step[i]) for i, n in enumerate(names)}
    if not identity:                          # the step's local coordinates back in parameters
        values = cls.unchart(u0 + step[idx])
        start = {} if values is None else {**start, **values}
    unid = ()
    if identity:
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        corr = cov / np.maximum(np.outer(sd, sd), 1e-300)
        plo, phi = params.bounds()
        unid = tuple(n for n in own if poorly_determined(
            start[n], float(sd[names.index(n)]), float(phi[names.index(n)] - plo[names.index(n)]),
            [abs(corr[names.index(n), j]) for j in range(len(names)) if j != names.index(n)]))
    r0 = np.array([max(c.rms, 1e-300) ** 2 for c in base.channels.values()])
    r1 = np.maximum(np.mean(e1 ** 2, axis=0), 1e-300)
    n_eff = np.array([independent_samples(e1[:, c]) for c in range(e1.shape[1])])
    gain = np.log(r0 / r1)
    lr = float(np.sum(n_eff * np.maximum(gain, 0.0)))
    dbic = -lr + len(cls.parameters) * math.log(max(n_eff.sum(), 2.0))
    explained = max(0.0, float(np.sum(data.n * gain)))
    rms = {c: float(np.sqrt(v)) for c, v in zip(base.channels, r1)}
    weighted = weighted_cost(e0 - J @ step, base)
    return Screen(effect, lr, dbic, explained, rms, tuple(float(v) for v in n_eff), bool(dbic < PASS_BIC),
                  start, unid, weighted)


def weighted_cost(e: np.ndarray, base: FitResult) -> float:
    """``0.5 sum (e / sigma)^2`` of residuals ``e`` (N x 4), ``sigma`` the RMS of ``base`` per channel."""
    sig = np.array([max(c.rms, 1e-300) for c in base.channels.values()])
    return 0.5 * float(np.sum((e / sig[None, :]) ** 2))


def poorly_determined(value: float, sigma: float | None, span: float, correlations) -> bool:
    """The rule of :func:`estimator.diagnosis.candidates.unidentified` for one parameter.

    Parameters
    ----------
    value, sigma : float
        Its estimate and standard deviation (None or not finite: not determined).
    span : float
        The width of its physical bounds.
    correlations : sequence of float
        Its absolute correlations with the other free parameters.
    """
    if sigma is None or not np.isfinite(sigma):
        return True
    strongly = bool(len(correlations)) and max(correlations) > 0.999 and sigma > 0.1 * abs(value)
    return strongly or (sigma >= abs(value) and sigma >= 0.01 * span)


def _linearisation(model, bigger, data, base, params, own, sens):
    """Outputs at the absent point and the sensitivities to every free parameter there."""
    names = params.free_names
    J = np.zeros(data.y.shape + (len(names),))
    mine = params.free_only(own)
    if bigger.linear:
        # with its own parameters at zero the effect is absent exactly, and the outputs come with
        # their sensitivities (one evaluation, not two); an instrument is absent only far above
        # the motion, and its outputs are checked first
        exact = not np.any(mine.vector())
        p = predict(bigger, mine, data, jacobian=True) if exact else None
        y0 = p.y if exact else predict(bigger, params, data, jacobian=False).y
        scale = np.max(np.abs(sens.y), axis=0) + 1e-300
        if np.max(np.abs(y0 - sens.y) / scale) > 1e-9:
            # not absent to rounding (an instrument far above the motion): the bigger model throughout
            p = predict(bigger, params, data, jacobian=True)
            return p.y, p.jac.copy()
        if p is None:
            p = predict(bigger, mine, data, jacobian=True)
        for k, n in enumerate(p.names):
            J[:, :, names.index(n)] = p.jac[:, :, k]
    else:
        # forward differences from the current outputs: the nonlinear term vanishes there, and the
        # nonlinear path's outputs agree with the linear path's to ~1e-6 of themselves; its
        # iterations start from the current model's states
        y0 = sens.y
        theta = mine.vector()
        lo, hi = mine.bounds()
        for k, n in enumerate(mine.free_names):
            span = hi[k] - lo[k] if np.isfinite(hi[k] - lo[k]) else 1.0
            h = 1e-6 * max(span, abs(theta[k]))
            h = h if theta[k] + h <= hi[k] else -h
            up = theta.copy()
            up[k] += h
            J[:, :, names.index(n)] = (predict(bigger, mine, data, up, jacobian=False, guess=sens.states).y
                                       - y0) / h
    base_names = list(sens.names)
    for i, n in enumerate(names):
        if n not in own:
            J[:, :, i] = sens.jac[:, :, base_names.index(n)]
    return y0, J


def _chart_derivative(cls, values: dict) -> np.ndarray:
    """``d chart / d parameters`` (k x k) at ``values``, by central differences."""
    order = [p.name for p in cls.parameters]
    T = np.zeros((len(order), len(order)))
    for j, n in enumerate(order):
        h = 1e-6 * max(abs(values[n]), 1e-3)
        up, down = dict(values), dict(values)
        up[n] += h
        down[n] -= h
        T[:, j] = (np.array(cls.chart(up)) - np.array(cls.chart(down))) / (2 * h)
    return T


def _ml_step(e0, J, lo, hi, base):
    """Residuals after the linearised maximum-likelihood step inside the bounds; the step of its
    first pass, weighted by the current fit's noise levels (a refit's start: the noise passes of
    the refit then settle from where the current fit's did); the last pass's covariance (the
    inverse of the weighted information, unconstrained)."""
    n, m, P = J.shape
    sig = np.array([max(c.rms, 1e-300) for c in base.channels.values()])
    e1, step, cov = e0, np.zeros(P), np.full((P, P), np.inf)
    first = None
    for _ in range(ML_PASSES):
        A = (J / sig[None, :, None]).reshape(-1, P)
        b = (e0 / sig[None, :]).ravel()
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0] = 1.0
        # the problem reduced to its triangular factor: P rows instead of N x 4
        q, r = np.linalg.qr(A / scale)
        qb = q.T @ b
        step, *_ = np.linalg.lstsq(r, qb, rcond=None)
        if np.any(step < lo * scale) or np.any(step > hi * scale):
            step = lsq_linear(r, qb, bounds=(lo * scale, hi * scale), method="bvls").x
        step = step / scale
        rinv = np.linalg.pinv(r)
        cov = (rinv @ rinv.T) / np.outer(scale, scale)
        first = step if first is None else first
        e1 = e0 - J @ step
        sig = np.maximum(np.sqrt(np.mean(e1 ** 2, axis=0)), 1e-300)
    return e1, first, cov
