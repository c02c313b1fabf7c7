"""The examples of docs/batch.md, produced by running the commands they quote.

    python docs/batch_examples.py                        # run them, write their output into batch.md
    python docs/batch_examples.py --check                # exit 1 (and say where) if batch.md quotes otherwise
    python docs/batch_examples.py --check --scheduler tcp://HOST:PORT    # on an existing cluster

The commands run in a scratch folder holding a link to the repository's ``recordings/``,
so that they read exactly as quoted.  ``--scheduler`` is added to every ``spinfit batch``
that computes (the figures do not depend on the cluster; it saves a local cluster's start
per command).  Each quoted block sits between ``<!-- example: NAME -->`` and ``<!-- end -->``
in docs/batch.md; only the stdout of each command is quoted (stderr has the dashboard's
port).  Without ``--check`` the plots are copied to ``docs/images/``.  tests/service/test_batch_doc.py
runs the check.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from example_blocks import quoted, write_or_check

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "batch.md"

SWEEP = ["batch", "simulate", "recordings/scenarios/table1.json", "--noisy", "--seeds", "4",
         "--vary", "gyro_wn=100,150,200,300,1000", "-o", "sweep.parquet"]
SWEEP_REPORT = ["batch", "report", "sweep.parquet", "--coefficients", "Cma,Cza", "--plot", "sweep.png"]
HISTORY = ["batch", "history", "recordings/long_flight.mcap", "recordings/table1_noisy.mcap", "--window", "0.5",
           "--step", "0.5", "--end", "2.0", "--effects", "trim,gyro_dynamics,accel_dynamics",
           "--fix", "accel_wn=400,accel_zeta=0.7", "-o", "coast.parquet"]
HISTORY_REPORT = ["batch", "report", "coast.parquet", "--coefficients", "Cma,Cza", "--plot", "coast.png"]
IMAGES = {"sweep.png": "batch_sweep.png", "coast.png": "batch_coast.png"}


def run(argv: list[str], folder: Path, scheduler: str | None) -> list[str]:
    """The stdout lines of ``spinfit ARGV`` run in ``folder``."""
    extra = ["--scheduler", scheduler] if scheduler and argv[1] != "report" else []
    p = subprocess.run([sys.executable, "-m", "service.cli", *argv, *extra], cwd=folder, capture_output=True,
                       text=True)
    if p.returncode not in (0, 3):
        raise SystemExit(f"spinfit {' '.join(argv)} failed: {p.stderr.strip()}")
    return p.stdout.rstrip("\n").split("\n")


def blocks(scheduler: str | None, images: bool) -> dict[str, str]:
    """Every example block of the page, from one run of each command."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "recordings").symlink_to(ROOT / "recordings")
        sweep = run(SWEEP, folder, scheduler)
        sweep_report = run(SWEEP_REPORT, folder, scheduler)
        coast = run(HISTORY, folder, scheduler)
        coast_report = run(HISTORY_REPORT, folder, scheduler)
        again = run(SWEEP, folder, scheduler)
        if images:
            for made, kept in IMAGES.items():
                shutil.copy(folder / made, ROOT / "docs" / "images" / kept)
    return {"sweep": quoted(SWEEP, sweep), "sweep_report": quoted(SWEEP_REPORT, sweep_report),
            "coast": quoted(HISTORY, coast), "coast_report": quoted(HISTORY_REPORT, coast_report),
            "again": quoted(SWEEP, again)}


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    check = "--check" in args
    scheduler = args[args.index("--scheduler") + 1] if "--scheduler" in args else None
    return write_or_check(DOC, blocks(scheduler, images=not check), check, "batch_examples.py")


if __name__ == "__main__":
    sys.exit(main())
