"""Group-generic sensor terms; each catalog file binds one to a group.

The gyro group owns channels ``q, r``; the accelerometer group ``ay, az``.
"""

from __future__ import annotations

import numpy as np

from ...data import GROUPS
from .base import Effect, Stage


class Misalignment(Effect):
    """Sensor axes rolled from the body axes by ``phi``.

    Notes
    -----
    ``[a, b] -> [a cos phi + b sin phi, -a sin phi + b cos phi]``
    """

    stage = Stage.MISALIGNMENT
    angle: str

    def sense(self, y, x, xdot, p, ctx):
        i, j = GROUPS[self.group]
        phi = p[self.angle]
        c, s = np.cos(phi), np.sin(phi)
        a, b = y[i], y[j]
        y = list(y)
        y[i], y[j] = a * c + b * s, -a * s + b * c
        return y


class Scale(Effect):
    """Scale-factor error: ``output = (1 + k) input`` on both channels of the group."""

    stage = Stage.SCALE
    factor: str

    def sense(self, y, x, xdot, p, ctx):
        k = p[self.factor]
        return [v * (1.0 + k) if n in GROUPS[self.group] else v for n, v in enumerate(y)]


class Dynamics(Effect):
    """Second-order instrument on each channel of the group.

    Notes
    -----
    ``z'' + 2 zeta wn z' + wn^2 z = wn^2 input`` (seed Eq. 5-7, the paper's
    ``lambda = zeta wn``), in steady state with the motion at the first sample.
    """

    stage = Stage.DYNAMICS
    wn: str
    zeta: str

    def natural(self, p):
        return p[self.wn], p[self.zeta]

    def input_of(self, z, dz, d2z, p):
        """The input that made the output ``z`` with rates ``dz`` and ``d2z``: the
        equation solved for it, ``input = z + (2 zeta / wn) z' + z'' / wn^2``."""
        wn, zeta = self.natural(p)
        return z + (2.0 * zeta / wn) * dz + d2z / wn ** 2

    SLOWEST = 0.5
    """Lowest plausible natural frequency, as a fraction of the fast body-axis mode."""

    ABSENT = 30.0
    """Natural frequency, as a multiple of the fast mode, at which the instrument counts as
    absent for the score test: it lags that mode by 2.7 degrees (damping 0.7), a first-order
    change that the local coordinates of :meth:`chart` absorb."""

    @classmethod
    def absent(cls, fast_omega):
        """The instrument is absent at an infinite natural frequency; this is a finite one
        ``ABSENT`` times the fast mode (inside the bounds), damping 0.7."""
        hi = next(p for p in cls.parameters if p.name == cls.wn).bounds[1]
        return {cls.wn: float(min(cls.ABSENT * max(fast_omega, 1.0), 0.5 * hi)), cls.zeta: 0.7}

    @classmethod
    def chart(cls, values):
        """``b = 2 zeta / wn`` and ``c = 1 / wn^2``, the coefficients of the instrument's
        transfer function ``1 / (1 + b s + c s^2)``: both zero where it is absent, both
        positive for a physical instrument (a lag, not a lead)."""
        wn, zeta = values[cls.wn], values[cls.zeta]
        return 2.0 * zeta / wn, 1.0 / wn ** 2

    @classmethod
    def chart_bounds(cls):
        return (0.0, float("inf")), (0.0, float("inf"))

    @classmethod
    def unchart(cls, coordinates):
        """The inverse of :meth:`chart`: ``wn = 1 / sqrt(c)``, ``zeta = b wn / 2``; None where
        ``c <= 0`` (no instrument of finite frequency)."""
        b, c = (float(v) for v in coordinates)
        if not c > 0.0:
            return None
        wn = 1.0 / np.sqrt(c)
        return {cls.wn: float(wn), cls.zeta: float(0.5 * b * wn)}

    @classmethod
    def implausible(cls, values, fast_omega):
        """An instrument below half the motion's frequency would attenuate that motion at
        least threefold and lag it by over 150 degrees: no flight instrument is built so, and
        such a fit is the resonance imitating something else (an offset, a slow drift)."""
        wn = float(values[cls.wn])
        if fast_omega > 0 and wn < cls.SLOWEST * fast_omega:
            return (f"{cls.wn} = {wn:.3g} rad/s is below half the fast mode ({fast_omega:.3g} rad/s): "
                    "an instrument that slow would hide the motion it measures")
        return None


class Delay(Effect):
    """Pure time delay: ``output(t) = input(t - tau)``."""

    stage = Stage.DELAY
    tau: str

    def delay(self, p):
        return p[self.tau]


class Bias(Effect):
    """Constant offsets added to the group's two channels."""

    stage = Stage.BIAS
    offsets: tuple[str, str]

    def sense(self, y, x, xdot, p, ctx):
        i, j = GROUPS[self.group]
        y = list(y)
        y[i] = y[i] + p[self.offsets[0]]
        y[j] = y[j] + p[self.offsets[1]]
        return y
