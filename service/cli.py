"""``spinfit`` command line: one module per command under ``service/commands``.

Every command module defines ``NAME``, ``HELP``, ``add_arguments(parser)``
and ``run(args) -> int``.  Errors spinfit raises on purpose, and bad
command-line input, print one line naming the problem and exit non-zero.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# The estimator multiplies many small matrices; BLAS threads only contend there.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from estimator.errors import SpinfitError

from .console import say_line

COMMANDS = ("simulate", "import_csv", "fit", "history", "table1", "diagnose", "record", "repair", "replay", "serve", "demo", "batch")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not the usage block
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="spinfit", description=(
        "Instrument-aware aerodynamic identification of spinning vehicles from "
        "rate-gyro and accelerometer telemetry."))
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        mod = importlib.import_module(f"service.commands.{name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    if hasattr(args, "process_noise"):
        if args.process_noise is None:                  # the default: every kind
            from estimator.fitting.filter_error import PROCESS_NOISE_KINDS
            args.process_noise = PROCESS_NOISE_KINDS
        elif "filter-error" not in str(getattr(args, "method", "")):
            parser.exit(2, f"spinfit {args.command}: error: --process-noise needs --method filter-error "
                           "(output error has no process noise)\n")
    try:
        return int(args._run(args) or 0)
    except SpinfitError as exc:
        say_line(f"spinfit {args.command}: error: {exc}")
        return 1
    except FileNotFoundError as exc:
        say_line(f"spinfit {args.command}: error: no such file: {exc.filename}")
        return 1
    except (IsADirectoryError, PermissionError) as exc:
        say_line(f"spinfit {args.command}: error: {exc.strerror}: {exc.filename}")
        return 1
    except KeyboardInterrupt:
        say_line(f"spinfit {args.command}: interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
