"""``spinfit diagnose``: where the model fails, which effect is missing, what adding it does.

The candidates' refits run in worker processes (``--workers``, default one per
core this process may use); the results are the same whatever their number.
Long work shows a progress bar on stderr when stderr is a terminal (``tqdm``),
so that ``--json`` on stdout stays one clean object.
"""

from __future__ import annotations

import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

from estimator.diagnosis.loop import auto
from estimator.diagnosis.verdict import diagnose

from ..options import cores
from ..settings import check_writable
from .fit import add_method_argument, add_model_arguments, load

NAME = "diagnose"
HELP = "compare the model with the measurements and rank the missing effects that would explain the misfit"


def add_arguments(p):
    add_model_arguments(p)
    add_method_argument(p)
    p.add_argument("--auto", action="store_true",
                   help="add the best significant effect and refit, until the model is adequate")
    p.add_argument("--max-steps", type=int, default=6, help="with --auto: most effects to add (default 6)")
    p.add_argument("--max-refits", type=int, metavar="N",
                   help="most candidate refits (over the whole run with --auto); candidates left are "
                        "named as untried and nothing is added on a partial ranking")
    p.add_argument("--time-limit", type=float, metavar="SECONDS",
                   help="stop refitting candidates after this much wall time (the result then depends on "
                        "the machine's speed, and says it was cut)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="worker processes for the candidates' refits (default: one per core; 1: none)")
    p.add_argument("--rrd", metavar="PATH.rrd",
                   help="with --auto: write measured, model and residual of every step to a Rerun file")


@contextmanager
def refit_pool(workers: int):
    """A process pool of ``workers`` for the refits (None for one: they run in this process).

    On Linux the workers are forked (no second import of numpy and scipy); this command has
    no other thread when they start.
    """
    if workers <= 1:
        yield None
        return
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else None)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


TASKS = {"screen": "screening candidates", "refit": "refitting candidates",
         "afresh": "refitting candidates from the measured frequency"}
"""What the bar says for each :attr:`estimator.Progress.task`."""


class Bar:
    """A ``tqdm`` progress bar on stderr fed by :class:`estimator.Progress` reports; shown only
    when stderr is a terminal.  :meth:`write` prints a line on stdout above the bar."""

    def __init__(self, steps: bool):
        from tqdm import tqdm
        tqdm.monitor_interval = 0         # no monitor thread: the worker processes are forked
        self.bar = tqdm(total=1, file=sys.stderr, disable=None, leave=False, dynamic_ncols=True,
                        bar_format="{desc} {bar} {n_fmt}/{total_fmt} [{elapsed}]{postfix}")
        self.steps = steps
        self.key = None

    def __call__(self, p) -> None:
        if p.task == "step":
            return
        key = (p.step, p.task)
        if key != self.key:
            self.key = key
            self.bar.reset(total=p.total)
            where = f"step {p.step}: " if self.steps and p.step is not None else ""
            self.bar.set_description_str(f"{where}{TASKS.get(p.task, p.task)}", refresh=False)
        self.bar.n = p.done
        self.bar.set_postfix_str(p.item, refresh=False)
        self.bar.refresh()

    def write(self, line: str) -> None:
        self.bar.clear()
        print(line, flush=True)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def _step_line(i, step) -> str:
    rms = "  ".join(f"{c} {v:.4g} ({v / step.diagnosis.analysis.channels[c].noise_floor:.2f}x)"
                    for c, v in step.rms.items())
    what = "start" if step.added is None else f"+ {step.added}"
    if step.equivalent_to:
        what += f" (equivalent: {', '.join(step.equivalent_to)})"
    return f"step {i}: {what:<38} {rms}"


def run(args) -> int:
    from estimator.errors import ParameterError
    if args.max_steps < 1:
        raise ParameterError("--max-steps must be at least 1")
    if args.max_refits is not None and args.max_refits < 0:
        raise ParameterError("--max-refits must be a whole number, 0 or more")
    if args.time_limit is not None and not (args.time_limit > 0):
        raise ParameterError("--time-limit must be a positive number of seconds")
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers must be at least 1")
    if args.rrd and not args.auto:
        raise ParameterError("--rrd records the steps of --auto; add --auto")
    if args.rrd:
        check_writable("--rrd ", args.rrd)         # now, not after minutes of refits
    rec, s, data = load(args)
    workers = cores() if args.workers is None else args.workers
    bar = Bar(steps=args.auto)
    try:
        with refit_pool(workers) as pool:
            if not args.auto:
                d = diagnose(s.model, data, s.params, max_refits=args.max_refits, time_limit=args.time_limit,
                             progress=bar, executor=pool, method=args.method, process_noise=args.process_noise)
                bar.close()
                print(json.dumps(d.to_dict()) if args.json else d.report())
                return 0
            steps = _auto(args, s, data, bar, pool)
    finally:
        bar.close()
    if args.rrd:
        from ..rerun_steps import write_steps
        write_steps(args.rrd, data, steps)
        if not args.json:
            print(f"Rerun recording of the steps: {args.rrd}")
    final = steps[-1].diagnosis
    if args.json:
        print(json.dumps({"steps": [st.to_dict() for st in steps], "adequate": final.adequate,
                          "effects": list(final.result.model.effects), "stopped": steps[-1].stopped,
                          "final": final.to_dict()}))
        return 0
    if steps[-1].stopped:
        print(f"stopped: {steps[-1].stopped}")
    print()
    print(final.report())
    print()
    print("the final model's fit:")
    print(final.result.report())
    return 0


def _auto(args, s, data, bar, pool):
    shown: list = []

    def show(step):
        if not args.json:
            bar.write(_step_line(len(shown), step))
        shown.append(step)

    if not args.json:
        bar.write(f"{'':<47} residual RMS (x noise floor) per channel")
    return auto(s.model, data, s.params, max_steps=args.max_steps, on_step=show, max_refits=args.max_refits,
                time_limit=args.time_limit, progress=bar, executor=pool, method=args.method,
                process_noise=args.process_noise)
