"""``spinfit batch fit|diagnose|history|simulate|report``: many recordings or simulated flights on Dask.

Each recording, or each simulated flight, is one task on a ``dask.distributed`` cluster
(a local one by default, an existing one with ``--scheduler``); the rows come back as the
tasks finish and go into one Parquet table.  A rerun with the same ``-o`` computes only
what is not there yet.  See docs/batch.md.
"""

from __future__ import annotations

import uuid

from estimator.errors import ParameterError
from estimator.fitting.filter_error import METHODS, PROCESS_NOISE_KINDS
from replay.json_file import read_json
from replay.vehicle_file import load_vehicle

from ..batch.execute import output_is_not_an_input, run_batch
from ..batch.plan import flight_identity, flight_tasks, recording_identity, recording_tasks
from ..batch.schemes import SCHEMES
from ..batch.sweep import axes
from ..batch.tasks import ModelOptions
from ..options import parse_weights, setup, split_names
from ..settings import check_writable
from .fit import add_method_argument, add_model_options, process_noise_kinds

NAME = "batch"
HELP = "fit, diagnose or run the history of many recordings, or sweep a simulated scenario, on a Dask cluster"


def add_cluster_options(p) -> None:
    p.add_argument("-o", "--output", required=True, metavar="RESULTS.parquet",
                   help="the results table; rerun with the same file to compute only what it lacks")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing Dask cluster's scheduler (default: a local cluster, started and stopped here)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--retry-errors", action="store_true",
                   help="compute again the tasks whose row in the results is an error")


def add_recordings(p) -> None:
    p.add_argument("recordings", nargs="+", metavar="RECORDING", help="flight recordings (.mcap)")
    add_model_options(p)
    p.add_argument("--send", action="store_true",
                   help="read each recording here and send its bytes to the workers (for workers that cannot "
                        "see these paths)")
    add_cluster_options(p)


def add_arguments(p):
    sub = p.add_subparsers(dest="batch_command", metavar="WHAT", parser_class=type(p), required=True)
    f = sub.add_parser("fit", help="fit every recording", description="fit every recording, one row each")
    add_recordings(f)
    f.add_argument("--weights", metavar="q=1,r=1,ay=1,az=1",
                   help="explicit weights on the squared residuals (default: maximum likelihood)")
    add_method_argument(f)

    d = sub.add_parser("diagnose", help="diagnose every recording",
                       description="diagnose every recording: the verdict and the fit, one row each")
    add_recordings(d)
    d.add_argument("--auto", action="store_true", help="add the best significant effect and refit, until adequate")
    d.add_argument("--max-steps", type=int, default=6, help="with --auto: most effects to add (default 6)")
    d.add_argument("--max-refits", type=int, metavar="N", help="most candidate refits per recording")
    add_method_argument(d)

    h = sub.add_parser("history", help="every window of every recording",
                       description="fit every window of every recording (warm-started along each), one row a window")
    add_recordings(h)
    h.add_argument("--window", type=float, required=True, metavar="S", help="window length (s)")
    h.add_argument("--step", type=float, required=True, metavar="S", help="spacing of the windows (s)")
    h.add_argument("--cycles", type=float, metavar="N",
                   help="lengthen each window to hold at least N cycles of the oscillation measured in it")
    add_method_argument(h)

    s = sub.add_parser("simulate", help="a sweep of simulated flights, each fitted and compared with its truth",
                       description="simulate a scenario at every point of a sweep with every seed, fit each flight "
                                   "by every scheme and method, and compare with the truth: one row a fit")
    s.add_argument("scenario", help="scenario file (the shape of recordings/scenarios/table1.json)")
    s.add_argument("--seeds", type=int, default=1, metavar="N", help="noise seeds 0 .. N-1 at every point (default 1)")
    s.add_argument("--vary", action="append", metavar="NAME=LO:HI:STEPS",
                   help="sweep a scenario value (or NAME=V1,V2,...); repeatable: every combination")
    s.add_argument("--method", default="output-error", metavar="METHOD,...",
                   help=f"estimation methods, comma-separated ({', '.join(METHODS)}; default output-error)")
    s.add_argument("--process-noise", type=process_noise_kinds, default=None, metavar="gusts,moment",
                   help="with the filter-error method, the process noise estimated (default both; the others held "
                        "at zero)")
    s.add_argument("--schemes", default=",".join(SCHEMES), metavar="SCHEME,...",
                   help="standard: ideal sensors; instrument: the instruments' dynamics at their handbook values "
                        f"(default {','.join(SCHEMES)})")
    s.add_argument("--noisy", action="store_true", help="the scenario's noisy_variant_sigma instead of noise_sigma")
    add_cluster_options(s)

    r = sub.add_parser("report", help="the table and plot of a batch's results",
                       description="a sweep's error against the swept value beside the Cramer-Rao bound, or a "
                                   "fleet's coefficients against Mach, as a table and a plot")
    r.add_argument("results", metavar="RESULTS.parquet")
    r.add_argument("--plot", metavar="OUT.png", help="write the figure")
    r.add_argument("--coefficients", metavar="NAME,...",
                   help="the coefficients to show (default: those fitted, Cma first)")
    r.add_argument("--json", action="store_true", help="print the table as one JSON object")


def _choices(text: str, allowed, option: str) -> tuple:
    names = tuple(dict.fromkeys(split_names(text)))
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise ParameterError(f"{option} {text!r}: expected one or more of {', '.join(allowed)}")
    return names


def _check_cluster_options(args) -> None:
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers must be at least 1")
    if args.workers is not None and args.scheduler:
        raise ParameterError("--workers sizes the local cluster; an existing cluster (--scheduler) has its own")
    check_writable("-o ", args.output)


def _model_options(args, weights=None) -> ModelOptions:
    setup(args.effects, args.fix, args.free, args.guess)           # bad names fail here, in one line
    return ModelOptions(effects=args.effects, fix=tuple(args.fix or ()), free=tuple(args.free or ()),
                        guess=tuple(args.guess or ()), start=args.start, end=args.end,
                        vehicle=load_vehicle(args.vehicle) if args.vehicle else None, weights=weights,
                        method=getattr(args, "method", "output-error"),
                        process_noise=getattr(args, "process_noise", PROCESS_NOISE_KINDS))


def run(args) -> int:
    if args.batch_command == "report":
        from ..batch.report import report
        return report(args.results, plot=args.plot, coefficients=split_names(args.coefficients), as_json=args.json)
    _check_cluster_options(args)
    run_id = uuid.uuid4().hex[:12]
    kind = args.batch_command
    if kind == "simulate":
        if args.seeds < 1:
            raise ParameterError("--seeds must be at least 1")
        output_is_not_an_input(args.output, [args.scenario])
        scenario = read_json(args.scenario, "scenario file")
        sweep = axes(scenario, args.vary)
        schemes = _choices(args.schemes, SCHEMES, "--schemes")
        methods = _choices(args.method, METHODS, "--method")
        tasks = flight_tasks(scenario, sweep, args.seeds, args.noisy, schemes, methods, run_id, args.process_noise)
        identity = flight_identity(scenario, sweep, args.noisy, schemes, methods, args.process_noise)
    else:
        output_is_not_an_input(args.output, args.recordings)
        options = _model_options(args, parse_weights(getattr(args, "weights", None)))
        more = {}
        if kind == "history":
            if not (args.window > 0 and args.step > 0):
                raise ParameterError(f"--window {args.window} and --step {args.step} must be positive")
            if args.cycles is not None and not args.cycles > 0:
                raise ParameterError(f"--cycles {args.cycles:g} must be positive")
            more = {"window": args.window, "step": args.step, "cycles": args.cycles}
        elif kind == "diagnose":
            if args.max_steps < 1:
                raise ParameterError("--max-steps must be at least 1")
            if args.max_refits is not None and args.max_refits < 0:
                raise ParameterError("--max-refits must be a whole number, 0 or more")
            more = {"auto": args.auto, "max_steps": args.max_steps, "max_refits": args.max_refits}
        tasks = recording_tasks(args.recordings, kind, options, run_id, send=args.send, **more)
        identity = recording_identity(kind, options, **more)
    outcome = run_batch(tasks, identity, args.output, scheduler=args.scheduler, workers=args.workers,
                        retry_errors=args.retry_errors, what=f"batch {kind}")
    print(f"wrote {args.output}: {outcome.rows} rows; {outcome.total} tasks, {outcome.computed} computed now, "
          f"{outcome.skipped} done before" + (f"; {outcome.errors} {'task' if outcome.errors == 1 else 'tasks'} with "
                                              "an error row (its error column says why)" if outcome.errors else ""))
    return 3 if outcome.errors else 0
