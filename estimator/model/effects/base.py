"""What every effect is: its parameters and the terms it adds.

An effect is structure only (a stateless object); its fitted numbers live in
a :class:`~estimator.model.parameters.ParameterSet`.  Every formula is written with
plain arithmetic on numpy arrays so that it works unchanged on real and on
complex inputs (the estimator differentiates by complex step) and on any
broadcast shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any, ClassVar, Mapping

from ...data import Vehicle
from ..parameters import Parameter


class Stage(IntEnum):
    """Where an effect acts; sensor stages are applied in this order (physics.md)."""

    VEHICLE = 0
    LEVER_ARM = 1
    MISALIGNMENT = 2
    SCALE = 3
    DYNAMICS = 4
    DELAY = 5
    BIAS = 6


@dataclass(frozen=True)
class Context:
    """Vehicle constants and flight conditions for the samples being evaluated.

    ``V``, ``qbar``, ``p`` and ``pdot`` (the spin's rate of change, rad/s^2) are arrays
    that broadcast against the state.
    """

    vehicle: Vehicle
    V: Any
    qbar: Any
    p: Any
    pdot: Any = 0.0

    @property
    def qS(self):
        """``qbar S`` (N)."""
        return self.qbar * self.vehicle.ref_area

    @property
    def qSd(self):
        """``qbar S d`` (N m)."""
        return self.qbar * self.vehicle.ref_area * self.vehicle.diameter


@dataclass(frozen=True)
class Motion:
    """Lateral state ``v, w`` (m/s), ``q, r`` (rad/s); arrays of one shape."""

    v: Any
    w: Any
    q: Any
    r: Any


@dataclass
class Loads:
    """Lateral forces ``Fy, Fz`` (N) and moments ``My, Mz`` (N m)."""

    Fy: Any
    Fz: Any
    My: Any
    Mz: Any


Values = Mapping[str, Any]


class Effect:
    """Base class of the effect catalog.

    Subclasses set ``name`` (the canonical name users type), ``parameters``,
    ``stage`` and, for sensor effects, ``group`` (``"gyro"`` or ``"accel"``),
    and implement the hook of their stage:

    - ``Stage.VEHICLE``: :meth:`add_loads`
    - ``LEVER_ARM``, ``MISALIGNMENT``, ``SCALE``, ``BIAS``: :meth:`sense`
    - ``DYNAMICS``: :meth:`natural` returning ``(wn, zeta)``
    - ``DELAY``: :meth:`delay` returning ``tau``
    """

    name: ClassVar[str]
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    stage: ClassVar[Stage]
    group: ClassVar[str | None] = None
    linear: ClassVar[bool] = True
    summary: ClassVar[str] = ""

    def add_loads(self, loads: Loads, x: Motion, p: Values, ctx: Context) -> None:
        """Add this effect's terms to ``loads`` in place."""
        raise NotImplementedError

    def sense(self, y: list, x: Motion, xdot: Motion, p: Values, ctx: Context) -> list:
        """Transform the sensor signals ``[q, r, ay, az]``; return the new list."""
        raise NotImplementedError

    def natural(self, p: Values) -> tuple[Any, Any]:
        """Natural frequency (rad/s) and damping ratio of the instrument group."""
        raise NotImplementedError

    def delay(self, p: Values) -> Any:
        """Pure time delay (s) of the instrument group."""
        raise NotImplementedError

    @classmethod
    def absent(cls, fast_omega: float) -> dict[str, float]:
        """Values of the effect's parameters at which it adds nothing to the outputs of a
        vehicle whose fast body-axis mode is ``fast_omega`` (rad/s): where the score test of
        :mod:`estimator.diagnosis.screen` looks at it.  Every parameter at zero, unless the
        effect's absence lies elsewhere (an instrument's lies at an infinite natural frequency,
        so it gives a finite one far above the motion)."""
        return {p.name: 0.0 for p in cls.parameters}

    @classmethod
    def chart(cls, values: Values) -> tuple:
        """The effect's local coordinates at parameter ``values``: zero where it is absent and
        growing with its size, so that the score test steps in them and keeps each inside
        :meth:`chart_bounds`.  Default: the parameters themselves, in declaration order."""
        return tuple(values[p.name] for p in cls.parameters)

    @classmethod
    def unchart(cls, coordinates) -> dict[str, float] | None:
        """The parameter values at local ``coordinates`` of :meth:`chart` (None where none
        has them).  Default: the coordinates themselves."""
        return {p.name: float(v) for p, v in zip(cls.parameters, coordinates)}

    @classmethod
    def chart_bounds(cls) -> tuple:
        """``(lo, hi)`` of each local coordinate of :meth:`chart`: the parameters' bounds by default."""
        return tuple(p.bounds for p in cls.parameters)

    @classmethod
    def implausible(cls, values: Values, fast_omega: float) -> str | None:
        """Why fitted ``values`` make no physical sense for this effect on a vehicle whose
        fast body-axis mode is ``fast_omega`` (rad/s); None when they do."""
        return None

    def __repr__(self):
        return f"<effect {self.name}>"
