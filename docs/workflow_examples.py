"""The examples of docs/workflow.md, produced by running the commands they quote.

    python docs/workflow_examples.py           # run the commands, write their output into workflow.md
    python docs/workflow_examples.py --check   # exit 1 (and say where) if workflow.md quotes otherwise

Each quoted block sits between ``<!-- example: NAME -->`` and ``<!-- end -->``
in docs/workflow.md.  The only part of the output that changes from run to
run, a fit's milliseconds, is written as ``... ms``.  tests/test_workflow_doc.py
runs the check.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from example_blocks import quoted, write_or_check

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "workflow.md"
RECORDING = "recordings/long_flight.mcap"

COMMANDS = {
    "diagnose": ["diagnose", RECORDING, "--end", "0.5"],
    "auto": ["diagnose", RECORDING, "--end", "0.5", "--auto"],
}


def run(argv: list[str]) -> str:
    """What ``spinfit ARGV`` prints on stdout, run from the repository's root."""
    p = subprocess.run([sys.executable, "-m", "service.cli", *argv], cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"spinfit {' '.join(argv)} failed: {p.stderr.strip()}")
    return re.sub(r"\d+\.\d ms\)", "... ms)", p.stdout)


def blocks() -> dict[str, str]:
    """Every example block of the page, from one run of each command."""
    first = run(COMMANDS["diagnose"]).rstrip("\n").split("\n")
    table_end = next(i for i, line in enumerate(first) if line.startswith("(significant first"))
    summary = first[-1]
    sentences = [s.strip() for s in summary.split(";")]
    lag = next(s for s in sentences if s.startswith("the gyros (q, r) lag"))
    explains = summary[summary.index("gyro_dynamics explains it"):]
    explains = explains[:explains.index(". Weaker")] + "." if ". Weaker" in explains else explains
    auto = run(COMMANDS["auto"]).rstrip("\n").split("\n")
    steps = [line for line in auto if line.startswith("step ") or line.lstrip().startswith("residual RMS")]
    final = auto[auto.index("the final model's fit:"):]
    return {
        "diagnose": quoted(COMMANDS["diagnose"], first[:table_end + 1] + ["", "..."]),
        "summary": "\n".join(["> " + lag + "; ...", ">", "> " + explains]),
        "auto": quoted(COMMANDS["auto"], steps + ["..."] + final),
    }


def main(argv=None) -> int:
    check = "--check" in (argv if argv is not None else sys.argv[1:])
    return write_or_check(DOC, blocks(), check, "workflow_examples.py")


if __name__ == "__main__":
    sys.exit(main())
