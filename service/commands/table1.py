"""``spinfit table1``: the seed paper's Table 1, side by side with ours."""

from __future__ import annotations

import json

from ..table1 import reproduce

NAME = "table1"
HELP = "reproduce the seed paper's Table 1: standard scheme against instrument modelling"


def add_arguments(p):
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--seed", type=int, default=0, help="noise seed of the noisy variant (default 0)")


def run(args) -> int:
    table = reproduce(seed=args.seed)
    print(json.dumps(table.to_dict()) if args.json else table.report())
    return 0
