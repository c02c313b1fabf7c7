"""Command-line and request options shared by fit, diagnose and serve.

Turns what a user types (effect lists, ``--fix NAME[=VALUE]``, ``--free``,
``--guess NAME=VALUE``, ``--weights q=1,...``) into a model and a parameter
set, with one-line errors naming what was wrong.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable, Mapping

from estimator.data import CHANNELS
from estimator.errors import ParameterError
from estimator.model.model import Model
from estimator.model.parameters import ParameterSet


def cores() -> int:
    """The cores this process may run on: the default number of worker processes (``diagnose
    --workers``, ``batch``'s local cluster)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:        # not on Linux
        return max(1, os.cpu_count() or 1)


def split_names(text: str | Iterable[str] | None) -> list[str]:
    """``"a,b, c"`` or repeated options -> ``["a", "b", "c"]``."""
    if text is None:
        return []
    items = [text] if isinstance(text, str) else list(text)
    return [n.strip() for item in items for n in item.split(",") if n.strip()]


def _number(name: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ParameterError(f"{name}={text!r}: expected a number") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name}={text!r}: expected a finite number")
    return v


def assignments(items: Iterable[str] | None, need_value: bool) -> dict[str, float | None]:
    """Parse ``NAME=VALUE`` (or bare ``NAME`` when values are optional)."""
    out: dict[str, float | None] = {}
    for item in split_names(items):
        if "=" in item:
            name, _, text = item.partition("=")
            out[name.strip()] = _number(name.strip(), text.strip())
        elif need_value:
            raise ParameterError(f"{item!r}: expected NAME=VALUE")
        else:
            out[item] = None
    return out


def parse_weights(text: str | None) -> dict[str, float] | None:
    """``"q=1,r=1,ay=0.5"`` -> weights; channels not named get weight 1."""
    if text is None:
        return None
    given = assignments([text], need_value=True)
    unknown = set(given) - set(CHANNELS)
    if unknown:
        raise ParameterError(f"unknown channel(s) {', '.join(sorted(unknown))} in --weights; "
                             f"channels are {', '.join(CHANNELS)}")
    w = {c: float(given.get(c, 1.0)) for c in CHANNELS}
    if any(v < 0 for v in w.values()) or not any(v > 0 for v in w.values()):
        raise ParameterError("weights must be >= 0 with at least one positive")
    return w


@dataclass(frozen=True)
class FitSetup:
    """A model and its starting parameter set (the values the user gave marked
    :attr:`~estimator.model.parameters.Entry.given`)."""

    model: Model
    params: ParameterSet


def setup(effects=None, fix=None, free=None, guess=None,
          instruments: Mapping[str, float] | None = None) -> FitSetup:
    """Build the model and parameters from user options.

    Order: declared defaults, then the recording's ``instruments`` values,
    then ``--guess`` values, then ``--free`` (which releases ties), then
    ``--fix`` (at the value given, or the current one).
    """
    model = Model(split_names(effects))
    params = model.default_parameters()
    for k, v in (instruments or {}).items():
        if k in params:
            params = params.with_value(k, v)
    names = set(params)

    def check(name: str, option: str):
        if name not in names:
            raise ParameterError(f"{option} {name}: no such parameter in this model "
                                 f"({model}); its parameters are {', '.join(params)}")

    for name, value in assignments(guess, need_value=True).items():
        check(name, "--guess")
        params = params.given_value(name, value)
    for name in split_names(free):
        check(name, "--free")
        params = params.freed(name)
    for name, value in assignments(fix, need_value=False).items():
        check(name, "--fix")
        params = params.fixed(name, value, given=True)
    return FitSetup(model, params)
