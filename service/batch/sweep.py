"""A sweep over scenario values: ``--vary NAME=LO:HI:STEPS`` (or ``NAME=V1,V2,...``).

A name is looked up in the scenario file's sections (:data:`SECTIONS`: the truth, the
instruments' handbook values, the initial state, constant flight conditions, the noise,
the turbulence, each effect's parameters, the sample rate and the duration); a name found
in two sections is written with its section, ``noise_sigma.q``.  Several ``--vary`` give
every combination of their values.
"""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from estimator.errors import ParameterError

SECTIONS = ("truth", "instruments", "initial_state", "flight", "noise_sigma", "noisy_variant_sigma",
            "turbulence")
"""The scenario's objects of numbers a swept name may belong to (and ``effects.NAME``)."""

TOP = ("sample_rate_hz", "duration_s")
"""Numbers at the scenario's top level that may be swept."""


@dataclass(frozen=True)
class Axis:
    """One swept value: where it sits in the scenario and the values it takes.

    Attributes
    ----------
    name : str
        As the user wrote it (the results' column is ``swept_<name>``).
    path : tuple of str
        Keys from the scenario's top level to the number.
    values : tuple of float
    """

    name: str
    path: tuple[str, ...]
    values: tuple[float, ...]

    @property
    def column(self) -> str:
        return f"swept_{self.name}"


def _number(text: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ParameterError(f"--vary {where}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ParameterError(f"--vary {where}: {text!r} is not a finite number")
    return v


def parse_values(name: str, text: str) -> tuple[float, ...]:
    """``LO:HI:STEPS`` (evenly spaced, both ends included) or ``V1,V2,...``."""
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise ParameterError(f"--vary {name}={text}: expected LO:HI:STEPS or V1,V2,...")
        lo, hi = _number(parts[0], name), _number(parts[1], name)
        try:
            steps = int(parts[2])
        except ValueError:
            raise ParameterError(f"--vary {name}={text}: STEPS {parts[2]!r} is not a whole number") from None
        if steps < 1 or (steps == 1 and lo != hi):
            raise ParameterError(f"--vary {name}={text}: STEPS must be at least 2 (1 when LO equals HI)")
        return tuple(float(v) for v in np.linspace(lo, hi, steps))
    values = tuple(_number(v.strip(), name) for v in text.split(",") if v.strip())
    if not values:
        raise ParameterError(f"--vary {name}=: no value given")
    return values


def locate(scenario: Mapping, name: str) -> tuple[str, ...]:
    """Where the number ``name`` sits in the scenario file's object (see module docstring)."""
    if "." in name:
        path = tuple(name.split("."))
        node = scenario
        for key in path:
            if not isinstance(node, Mapping) or key not in node:
                raise ParameterError(f"--vary {name}: the scenario has no {name}")
            node = node[key]
        if isinstance(node, bool) or not isinstance(node, (int, float)):
            raise ParameterError(f"--vary {name}: the scenario's {name} is not a number")
        return path
    found = [(s, name) for s in SECTIONS if isinstance(scenario.get(s), Mapping) and name in scenario[s]]
    found += [("effects", e, name) for e, values in (scenario.get("effects") or {}).items()
              if isinstance(values, Mapping) and name in values]
    if name in TOP and name in scenario:
        found.append((name,))
    if not found:
        raise ParameterError(f"--vary {name}: no such number in the scenario (looked in {', '.join(SECTIONS)}, "
                             f"effects.*, {', '.join(TOP)})")
    if len(found) > 1:
        raise ParameterError(f"--vary {name}: in more than one place; write one of "
                             + ", ".join(".".join(p) for p in found))
    path = found[0]
    if path[0] == "flight" and isinstance(scenario["flight"].get(name), list):
        raise ParameterError(f"--vary {name}: the flight's {name} is a list of knots, not one number")
    return path


def axes(scenario: Mapping, items) -> tuple[Axis, ...]:
    """The ``--vary`` options as axes of the sweep."""
    out = []
    for item in items or ():
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError(f"--vary {item!r}: expected NAME=LO:HI:STEPS or NAME=V1,V2,...")
        if any(a.name == name for a in out):
            raise ParameterError(f"--vary {name}: given twice")
        out.append(Axis(name, locate(scenario, name), parse_values(name, text.strip())))
    return tuple(out)


def points(scenario_axes: tuple[Axis, ...]) -> list[tuple[tuple[str, float], ...]]:
    """Every combination of the axes' values, as ``((name, value), ...)``; one empty point
    when nothing is swept."""
    return [tuple(zip((a.name for a in scenario_axes), combo))
            for combo in itertools.product(*(a.values for a in scenario_axes))]


def applied(scenario: Mapping, scenario_axes: tuple[Axis, ...], point) -> dict:
    """A copy of the scenario file's object with the point's values in place."""
    out = copy.deepcopy(dict(scenario))
    for axis, (_, value) in zip(scenario_axes, point):
        node = out
        for key in axis.path[:-1]:
            node = node[key]
        node[axis.path[-1]] = value
    return out


__all__ = ["Axis", "axes", "points", "applied", "locate", "parse_values", "SECTIONS", "TOP"]
