"""``spinfit fit``: the instrument-aware output-error fit of a recording."""

from __future__ import annotations

import argparse
import json
import sys
import time

from estimator.fitting.filter_error import METHODS, PROCESS_NOISE_KINDS
from estimator.fitting.output_error import fit
from estimator.fitting.result import FitProgress
from replay.recording import read_recording
from replay.vehicle_file import load_vehicle

from ..console import say_line
from ..options import parse_weights, setup

NAME = "fit"
HELP = "fit the model to a recorded flight and print the coefficients with their uncertainties"


def add_model_arguments(p):
    """Options shared by ``fit``, ``diagnose`` and ``history``."""
    p.add_argument("recording", help="flight recording (.mcap)")
    add_model_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def add_model_options(p):
    """The model and span options (shared with ``batch``)."""
    p.add_argument("--effects", default="", help="comma-separated effects to add to the base model "
                   "(e.g. trim,gyro_dynamics)")
    p.add_argument("--fix", action="append", metavar="NAME[=VALUE]",
                   help="fix a parameter (at VALUE, or its metadata/default value); repeatable")
    p.add_argument("--free", action="append", metavar="NAME,...",
                   help="free parameters (a tied one is released from its tie)")
    p.add_argument("--guess", action="append", metavar="NAME=VALUE", help="starting value; repeatable")
    p.add_argument("--start", type=float, help="start of the fitted span (s)")
    p.add_argument("--end", type=float, help="end of the fitted span (s)")
    p.add_argument("--vehicle", help="vehicle file (JSON) when the recording has no vehicle record")


def add_method_argument(p):
    """``--method``, shared by the commands that fit."""
    p.add_argument("--method", choices=METHODS, default="output-error",
                   help="output-error (default): all misfit is sensor noise; filter-error: a Kalman filter "
                        "inside the likelihood, with gusts and a moment disturbance estimated as process noise "
                        "(for real flights pushed around by turbulence: honest sigmas; docs/model.md); with "
                        "diagnose, the candidates judged by the filter-error likelihood and process noise weighed "
                        "against a missing effect")
    p.add_argument("--process-noise", type=process_noise_kinds, default=None, metavar="gusts,moment",
                   help="with --method filter-error, the process noise estimated (default both; the others held "
                        "at zero): gusts on the angles of attack and sideslip, a pitch and yaw moment disturbance")


def process_noise_kinds(text: str) -> tuple[str, ...]:
    """``gusts,moment`` -> ``("gusts", "moment")``; an unknown kind: an argparse error naming it."""
    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    unknown = [k for k in kinds if k not in PROCESS_NOISE_KINDS]
    if unknown or not kinds:
        raise argparse.ArgumentTypeError(f"{text!r}: expected some of {', '.join(PROCESS_NOISE_KINDS)}, "
                                         "comma-separated")
    return kinds


def add_arguments(p):
    add_model_arguments(p)
    p.add_argument("--weights", metavar="q=1,r=1,ay=1,az=1",
                   help="explicit weights on the squared residuals (default: maximum likelihood)")
    add_method_argument(p)
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help=f"show the fit's progress on stderr (default: once a fit has run "
                        f"{PROGRESS_AFTER:g} s)")


PROGRESS_AFTER = 2.0
"""Seconds a fit runs before its progress line appears (unless ``--progress``)."""


class ProgressLine:
    """A fit's progress on ``stream`` (stderr, never stdout: ``--json`` owns that), from
    ``after`` seconds on: on a terminal one line rewritten in place at most every
    0.25 s, elsewhere (a log) a line at most every 10 s.

    Call it with each :class:`~estimator.fitting.result.FitProgress`; :meth:`close` ends
    the line on a terminal.
    """

    def __init__(self, stream, *, after: float = PROGRESS_AFTER, clock=time.monotonic):
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.after = after
        self.every = 0.25 if self.tty else 10.0
        self.clock = clock
        self.start = clock()
        self.last = None
        self.width = 0

    def __call__(self, p: FitProgress) -> None:
        now = self.clock()
        if now - self.start < self.after or (self.last is not None and now - self.last < self.every):
            return
        self.last = now
        text = (f"spinfit fit: {p.stage}, pass {p.passes}: {p.evaluations} model "
                f"evaluation{'' if p.evaluations == 1 else 's'} ({p.jacobians} with the Jacobian) on "
                f"{p.samples} samples, cost {p.cost:.6g}, {now - self.start:.0f} s")
        if self.tty:
            self.stream.write("\r" + text.ljust(self.width))
            self.width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()


def load(args):
    """Recording, fit setup and data span from the shared options."""
    vehicle = load_vehicle(args.vehicle) if args.vehicle else None
    rec = read_recording(args.recording)
    s = setup(args.effects, args.fix, args.free, args.guess, rec.instruments())
    data = rec.flight_data(vehicle, args.start, args.end)
    for line in rec.report.lines():
        say_line(f"{args.recording}: {line}")
    return rec, s, data


def run(args) -> int:
    weights = parse_weights(args.weights)
    rec, s, data = load(args)
    line = None
    if args.progress is not False:
        line = ProgressLine(sys.stderr, after=0.0 if args.progress else PROGRESS_AFTER)
    try:
        result = fit(s.model, data, s.params, weights=weights, method=args.method,
                     process_noise=args.process_noise, progress=line)
    finally:
        if line is not None:
            line.close()
    if args.json:
        out = result.to_dict()
        out["recording"] = {"path": args.recording, **rec.report.as_dict()}
        print(json.dumps(out))
    else:
        print(result.report())
    return 0 if result.converged else 3
