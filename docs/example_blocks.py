"""The example blocks of a docs page, shared by the scripts that make them
(``workflow_examples.py``, ``batch_examples.py``).

A page's quoted block sits between ``<!-- example: NAME -->`` and ``<!-- end -->``;
a script runs the commands, builds each block's new text and calls :func:`write_or_check`.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path


def quoted(argv: list[str], lines: list[str]) -> str:
    """A fenced block: the command ``spinfit ARGV`` and the lines it printed."""
    return "\n".join(["```", f"$ spinfit {' '.join(argv)}", *lines, "```"])


def rewritten(doc: Path, text: str, new: dict[str, str]) -> str:
    """``text`` (the page ``doc``) with each example block replaced by ``new``'s."""
    def one(m):
        name = m.group(1)
        if name not in new:
            raise SystemExit(f"docs/{doc.name} has an example {name!r} that the script does not make")
        return f"<!-- example: {name} -->\n{new[name]}\n<!-- end -->"
    out, count = re.subn(r"<!-- example: (\w+) -->\n(?:.*?\n)??<!-- end -->", one, text, flags=re.S)
    if count != len(new):
        raise SystemExit(f"docs/{doc.name} has {count} example blocks; the script makes {len(new)}")
    return out


def write_or_check(doc: Path, new: dict[str, str], check: bool, script: str) -> int:
    """Write the blocks ``new`` into ``doc``; with ``check``, write nothing and return 1 (saying
    where, and to run ``script``) if the page quotes otherwise."""
    text = doc.read_text()
    out = rewritten(doc, text, new)
    if not check:
        doc.write_text(out)
        return 0
    if out == text:
        return 0
    for a, b in zip(text.splitlines(), out.splitlines()):
        if a != b:
            print(f"docs/{doc.name} quotes:\n  {a}\nbut the command prints:\n  {b}", file=sys.stderr)
            break
    print(f"run: python docs/{script}", file=sys.stderr)
    return 1
