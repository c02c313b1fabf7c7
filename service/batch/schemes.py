"""How a simulated flight is fitted: the seed paper's two schemes, the truth, the Cramer-Rao bound.

``standard``
    Ideal sensors: the scenario's effects without the instruments' dynamics and
    delays (the seed paper's standard scheme).
``instrument``
    The scenario's effects with the instruments' dynamics at their handbook values,
    known and fixed (the seed paper's instrument modelling).

Both always carry ``trim``.  The scenario's ``fit`` object, where it has one, says which
parameters are free (``free``) and which are fixed at what (``fixed``); without it the
model's declared defaults hold.  Output error weighs the channels as ``fit.weights`` say
(as ``spinfit table1`` does; the seed paper's unit weights for Table 1), maximum likelihood
without them; the filter-error method estimates the noise and takes no weights.  (With
maximum likelihood weights a model that misses the instruments' lag chooses which channels
to fit: on Table 1 it fits the gyros to their noise and leaves the accelerometers 60 times
above theirs in one seed, the other way round in the next.)

The Cramer-Rao bound of a flight is that of the instrument scheme (the true model) at the
true values with the true noise::

    F = sum_n sum_c J[n, c]^T J[n, c] / sigma_c^2,    bound_i = sqrt((F^-1)_ii)

It is the same for both schemes: what the flight's data can tell, whatever the model fitted.
It is not given (None) for a channel without noise, nor for a turbulent flight, where output
error's bound does not describe the data.
"""

from __future__ import annotations

import numpy as np

from estimator import Model, ParameterSet, Scenario, predict
from estimator.data import CHANNELS, FlightData
from estimator.errors import ParameterError
from estimator.fitting.strategy import ideal_sensor_model
from estimator.model.rigid_body import STATE_NAMES

SCHEMES = ("standard", "instrument")


def scheme_model(scenario: Scenario, scheme: str) -> Model:
    """The model a scheme fits to the scenario's flights."""
    if scheme not in SCHEMES:
        raise ParameterError(f"scheme {scheme!r}: expected one of {', '.join(SCHEMES)}")
    full = Model(dict.fromkeys(("trim",) + tuple(scenario.effects)))
    return ideal_sensor_model(full) if scheme == "standard" else full


def scheme_parameters(scenario: Scenario, model: Model) -> ParameterSet:
    """The starting parameter set: the scenario's ``fit`` object, the instruments at their handbook
    values (fixed)."""
    spec = scenario.fit or {}
    params = model.default_parameters()
    for name, value in (spec.get("fixed") or {}).items():
        if name in params and params[name].tie is None:
            params = params.fixed(name, float(value))
    free = spec.get("free")
    if free is not None:
        free = set(free)
        for name in params:
            entry = params[name]
            if entry.tie is not None:
                continue
            if name in free and not entry.free:
                params = params.freed(name)
            elif name not in free and entry.free:
                params = params.fixed(name)
    for name, value in scenario.instruments.items():
        if name in params and params[name].tie is None:
            params = params.fixed(name, value)
    return params


def scheme_weights(scenario: Scenario, method: str) -> dict | None:
    """The channel weights of a fit by ``method`` (module docstring)."""
    if method != "output-error":
        return None
    weights = (scenario.fit or {}).get("weights")
    return None if weights is None else {c: float(weights.get(c, 1.0)) for c in CHANNELS}


def truth(scenario: Scenario) -> dict[str, float]:
    """Every true value of the flight: the coefficients, the effects' parameters, the initial state."""
    return {**scenario.truth, **scenario.initial_state}


def cramer_rao(scenario: Scenario, data: FlightData, noise: dict) -> dict[str, float] | None:
    """The Cramer-Rao bound (a standard deviation) of each free parameter of the instrument scheme
    at the truth (module docstring); None where it does not apply."""
    sigma = np.array([float(noise.get(c, 0.0)) for c in CHANNELS])
    if scenario.turbulence or not np.all(sigma > 0):
        return None
    model = scheme_model(scenario, "instrument")
    params = scheme_parameters(scenario, model)
    true = truth(scenario)
    params = params.with_values({n: true[n] for n in params.free_names if n in true})
    jac = predict(model, params, data).jac                         # (N, 4, P)
    weighted = jac / sigma[None, :, None]
    F = np.einsum("ncp,ncq->pq", weighted, weighted)
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        return None
    return {n: float(np.sqrt(max(cov[i, i], 0.0))) for i, n in enumerate(params.free_names)}


def aerodynamic(names) -> list[str]:
    """The names that are not the initial state."""
    return [n for n in names if n not in STATE_NAMES]


__all__ = ["SCHEMES", "scheme_model", "scheme_parameters", "scheme_weights", "truth", "cramer_rao", "aerodynamic"]
