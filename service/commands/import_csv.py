"""``spinfit import csv``: a flight computer's CSV log (and a speed/altitude logger's) as a recording."""

from __future__ import annotations

import sys

from replay import presets
from replay.csv_import import TARGETS, UNITS, FileMap, import_csv
from replay.errors import RecordingError
from replay.vehicle_file import load_vehicle

NAME = "import"
HELP = "make a recording (.mcap) from a flight computer's CSV log"


def add_arguments(p):
    kinds = p.add_subparsers(dest="format", metavar="FORMAT", parser_class=type(p))
    c = kinds.add_parser("csv", help="a CSV log, columns mapped by name", description=(
        "Make a recording from a CSV log, and optionally a second log with the speed and altitude joined on "
        "time. Targets: " + ", ".join(f"{k} ({v[1]})" for k, v in TARGETS.items())
        + ". Units: " + ", ".join(UNITS) + "."))
    c.add_argument("files", nargs="*", metavar="FILE", help="the IMU log, then optionally the conditions log")
    c.add_argument("--preset", choices=presets.names(), help="a known logger's mapping (--list-presets)")
    c.add_argument("--list-presets", action="store_true", help="show each preset's mapping and exit")
    c.add_argument("--map", metavar="TARGET=[-]COL,...", help="the first file's columns (-COL flips the sign)")
    c.add_argument("--units", metavar="TARGET=UNIT,...", help="the first file's units (default SI)")
    c.add_argument("--map2", metavar="TARGET=[-]COL,...", help="the second file's columns (t, V, h, h_agl, P)")
    c.add_argument("--units2", metavar="TARGET=UNIT,...", help="the second file's units")
    c.add_argument("-o", "--output", metavar="OUT.mcap", help="the recording to write")
    c.add_argument("--vehicle", metavar="V.json", help="vehicle file written as the recording's vehicle record")
    c.add_argument("--site-elevation", type=float, metavar="M",
                   help="launch site elevation above sea level (m), for an altitude above ground (h_agl)")
    c.add_argument("--altitude-from", choices=("column", "speed"),
                   help="the altitude as logged, or the integral of the speed scaled to meet it at apogee "
                        "(default: the preset's, else column)")
    c.add_argument("--start", type=float, help="start of the recording (s, log time; default: burnout)")
    c.add_argument("--end", type=float, help="end of the recording (s, log time; default: apogee)")
    c.add_argument("--decimate", type=int, default=1, metavar="N",
                   help="keep every N-th IMU sample, low-passed first at 0.8 of the new Nyquist frequency "
                        "(zero phase): a fast log brought to a rate the filter-error method runs at, its noise "
                        "still white (default 1: as logged)")
    c.add_argument("--accept-axes", action="store_true",
                   help="write axes the data show to be left-handed or swapped, as they are")


def list_presets() -> str:
    out = []
    for name in presets.names():
        pr = presets.load(name)
        out += [f"{name}: {pr.description}", f"    {pr.options()}", ""]
    return "\n".join(out).rstrip()


def run(args) -> int:
    if args.format != "csv":
        raise RecordingError("spinfit import: give the format, csv (spinfit import csv --help)")
    if args.list_presets:
        print(list_presets())
        return 0
    if not args.files:
        raise RecordingError("no log given: spinfit import csv FILE [FILE2] (--preset NAME | --map ...) -o OUT.mcap")
    if len(args.files) > 2:
        raise RecordingError(f"{len(args.files)} files given: the IMU log and at most one conditions log")
    if not args.output:
        raise RecordingError("no output: give -o OUT.mcap")
    if args.preset and (args.map or args.map2):
        raise RecordingError("--preset and --map: give one (copy the preset's options from --list-presets to edit them)")
    if args.preset:
        preset = presets.load(args.preset)
        maps = list(preset.files)
        altitude_from = args.altitude_from or preset.altitude_from
    elif args.map:
        maps = [FileMap.parse(args.map, args.units)]
        if args.map2:
            maps.append(FileMap.parse(args.map2, args.units2))
        altitude_from = args.altitude_from or "column"
    else:
        raise RecordingError("give --preset NAME or --map TARGET=COLUMN,... (spinfit import csv --list-presets)")
    if len(maps) != len(args.files):
        raise RecordingError(f"{len(args.files)} file(s) given for a mapping of {len(maps)} "
                             f"({'the preset' if args.preset else '--map and --map2'})")
    vehicle = load_vehicle(args.vehicle) if args.vehicle else None
    out = import_csv(args.files, maps, site_elevation=args.site_elevation, start=args.start, end=args.end,
                     altitude_from=altitude_from, check_axes=not args.accept_axes,
                     decimate=args.decimate)
    for line in out.notes:
        print(line, file=sys.stderr)
    if args.preset:
        out.source["preset"] = args.preset
    path = out.write(args.output, vehicle)
    print(f"{path}: {out.imu_t.size} IMU and {out.flight_t.size} flight samples, {out.span[0]:.3f} - "
          f"{out.span[1]:.3f} s, Mach {out.mach.max():.2f} to {out.mach.min():.2f}"
          + ("" if vehicle else "; no vehicle record (give --vehicle V.json here or to fit)"))
    return 0
