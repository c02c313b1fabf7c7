"""``spinfit serve``: fit sliding windows of live (or replayed) telemetry, serve the results over REST."""

from __future__ import annotations

import argparse
import errno
import os
import signal
import socket
import threading
import time

from estimator.fitting.filter_error import METHODS
from replay.vehicle_file import load_vehicle

from ..console import say_line
from ..options import split_names
from ..pipeline import build_pipeline
from ..serial_source import DEFAULT_BAUD
from ..settings import AUTO, Settings, SettingsError
from ..worker import ESTIMATORS
from .fit import process_noise_kinds
from .record import positive_int, positive_seconds
from .replay import speed

NAME = "serve"
HELP = ("fit sliding windows of serial telemetry (or a replayed recording) and serve the coefficients "
        "over REST (Ctrl-C stops)")

TOKEN_ENV = "SPINFIT_TOKEN"


def port_number(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{text} is not a port number (0 .. 65535; 0 picks a free one)")
    return v


def add_model_arguments(p: argparse.ArgumentParser, effects: str = "") -> None:
    """Model and window options shared by ``serve`` and ``demo``."""
    p.add_argument("--effects", default=effects, help="comma-separated effects of the starting model "
                   f"(default: {effects or 'none, the base model'})")
    p.add_argument("--fix", action="append", default=[], metavar="NAME[=VALUE]",
                   help="fix a parameter (at VALUE, or its handbook/default value); repeatable")
    p.add_argument("--free", action="append", default=[], metavar="NAME,...", help="free parameters")
    p.add_argument("--guess", action="append", default=[], metavar="NAME=VALUE", help="starting value; repeatable")
    p.add_argument("--weights", metavar="q=1,r=1,ay=1,az=1", help="explicit channel weights (default: maximum likelihood)")
    p.add_argument("--window", type=positive_seconds, default=0.5, metavar="S", help="window length (s, default 0.5)")
    p.add_argument("--step", type=positive_seconds, default=0.25, metavar="S", help="window spacing (s, default 0.25)")
    p.add_argument("--estimator", choices=(AUTO,) + ESTIMATORS, default=AUTO,
                   help="auto (default): recursive when --step is at most a quarter of --window, else windows; "
                        "windows: fit every window exactly; recursive: update each window from the previous one, "
                        "propagating each sample once (windows must overlap; several times the throughput on short, "
                        "dense windows, estimates within a fraction of a sigma of the exact fits: benchmarks/README.md, "
                        "section 3; a window it cannot update is fitted exactly: docs/model.md)")
    p.add_argument("--method", choices=METHODS, default="output-error",
                   help="output-error (default) or filter-error: each window's output-error fit is then fitted "
                        "with a Kalman filter inside the likelihood, gusts and a moment disturbance estimated as "
                        "process noise (exact windows only; docs/model.md)")
    p.add_argument("--process-noise", type=process_noise_kinds, default=None, metavar="gusts,moment",
                   help="with --method filter-error, the process noise estimated (default both; the others held at zero)")
    p.add_argument("--max-backlog", type=positive_int, default=1, metavar="N",
                   help="complete windows that may wait for the fitter (default 1); from a serial link older ones "
                        "are skipped and counted, a replay waits for the fitter instead")


def add_api_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=port_number, default=8000, metavar="N", help="TCP port (default 8000; 0 picks one)")
    p.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="also answer requests whose Host header is NAME (repeatable; '*' for any). By default only "
                        "the names of --host are answered (127.0.0.1, localhost, ::1 for this machine; with "
                        "0.0.0.0 this machine's host names, localhost and any IP address), so a web page "
                        "cannot reach the API through DNS rebinding")
    p.add_argument("--token", metavar="T", help=f"require 'Authorization: Bearer T' to change the model and for "
                                                 f"GET /diagnosis (default: ${TOKEN_ENV} if set)")
    p.add_argument("--token-reads", action="store_true",
                   help="require the token for every endpoint, the reads too (not /docs and /openapi.json)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--serial", metavar="PORT", help="serial device (/dev/ttyUSB0, a pty) or pyserial URL")
    src.add_argument("--replay", metavar="REC.mcap", help="replay a recording instead of reading a port")
    p.add_argument("--baud", type=positive_int, default=DEFAULT_BAUD, metavar="B", help=f"baud rate (default {DEFAULT_BAUD})")
    p.add_argument("--speed", type=speed, default=1.0, metavar="X",
                   help="replay at up to X times real time (default 1; 0 = as fast as it reads). A replay waits "
                        "for the fitter, so every window is fitted at any speed and a slow fit slows the replay; "
                        "only a live --serial link skips windows (at real time the first exact fits, from data "
                        "guesses, can take longer than a step)")
    p.add_argument("--vehicle", metavar="FILE.json",
                   help="vehicle file (required with --serial; default with --replay: the recording's metadata)")
    add_model_arguments(p)
    add_api_arguments(p)
    p.add_argument("--rerun", default="off", metavar="TARGET",
                   help="off (default), spawn, save:PATH.rrd or connect[:URL]")
    p.add_argument("--record", metavar="OUT.mcap", help="keep everything ingested and every window result in OUT.mcap")


def say(command: str):
    """An event printer for the CLI: warnings, errors, model changes and source news (not every skip)."""
    def printer(level: str, message: str) -> None:
        if level == "info" and message.startswith("behind real time"):
            return
        say_line(f"spinfit {command}: {'' if level == 'info' else level + ': '}{message}")
    return printer


def check_listen(host: str, port: int) -> None:
    """Fail now, with one line, if the address cannot be listened on."""
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise SettingsError(f"--host {host}: {exc.strerror}") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            reason = "in use" if exc.errno == errno.EADDRINUSE else (exc.strerror or str(exc))
            raise SettingsError(f"cannot listen on {host}:{port}: {reason}") from None


def settings_from(args, **overrides) -> Settings:
    vehicle = load_vehicle(args.vehicle) if getattr(args, "vehicle", None) else None
    values = dict(
        serial=getattr(args, "serial", None), baud=getattr(args, "baud", DEFAULT_BAUD),
        replay=getattr(args, "replay", None), speed=getattr(args, "speed", 1.0), vehicle=vehicle,
        effects=tuple(split_names(args.effects)), fix=tuple(args.fix or ()),
        free=tuple(args.free or ()), guess=tuple(args.guess or ()), weights=args.weights, window=args.window,
        step=args.step, estimator=args.estimator, method=args.method, process_noise=args.process_noise, max_backlog=args.max_backlog, host=args.host, port=args.port,
        token=args.token if args.token is not None else os.environ.get(TOKEN_ENV) or None,
        token_reads=args.token_reads, allowed_hosts=tuple(args.allowed_host or ()),
        rerun=getattr(args, "rerun", "off"), record=getattr(args, "record", None))
    values.update(overrides)
    return Settings(**values)


def announce(command: str, host: str, port: int, token: bool, token_reads: bool = False) -> None:
    shown = f"[{host}]" if ":" in host else host
    guard = ("every endpoint needs the token" if token_reads else
             "model changes and /diagnosis need the token" if token else
             "no --token: anyone who can reach it may change the model")
    say_line(f"spinfit {command}: REST API at http://{shown}:{port} (OpenAPI at /docs; {guard})")


class Terminated(Exception):
    """SIGTERM, after uvicorn's graceful shutdown."""


def _terminated(signum, frame):
    raise Terminated()


def run(args) -> int:
    if args.serial and not args.vehicle:
        raise SettingsError("--serial needs --vehicle FILE.json (the telemetry carries no vehicle constants)")
    settings = settings_from(args)
    check_listen(settings.host, settings.port)
    pipeline = build_pipeline(settings, on_event=say(NAME))
    try:
        pipeline.open()                      # a bad port or an unwritable --record fails here, with one line
    except BaseException:
        pipeline.stop()
        raise
    from ..api.app import create_app
    from ..api.server import Server

    server = Server(create_app(settings, pipeline), settings.host, settings.port)

    def watch():
        while not server.server.started and not server.server.should_exit:
            time.sleep(0.05)
        if server.server.started:
            announce(NAME, settings.host, server.port, settings.token is not None, settings.token_reads)
    threading.Thread(target=watch, daemon=True).start()
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        server.server.run()                  # Ctrl-C or SIGTERM: graceful shutdown, the lifespan stops the pipeline
    except (KeyboardInterrupt, Terminated):  # uvicorn raises the captured signal again once it has shut down
        pass
    except SystemExit:                       # uvicorn could not start
        raise SettingsError(f"the REST API could not start on {settings.host}:{settings.port} "
                            "(see the message above)") from None
    finally:
        signal.signal(signal.SIGTERM, previous)
        pipeline.stop()
    counts = pipeline.worker.stats()
    say_line(f"spinfit serve: stopped; {counts['fitted']} windows fitted, {counts['skipped']} skipped, "
             f"{counts['failed']} failed" + (f"; results kept in {settings.record}" if settings.record else ""))
    return 0
