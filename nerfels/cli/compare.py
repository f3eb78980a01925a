"""``nerfels compare``: several evaluation runs in one table and one plot."""

from __future__ import annotations

import argparse

NAME = "compare"
HELP = "Overlay evaluation runs: one table row and one curve per run (table.md, curves.png, compare.json)."
EPILOG = """\
Each DIR is the --out folder of a `nerfels eval` run.  When the runs evaluated
different pairs, the table adds a section over the pairs common to all of them.

examples:
  nerfels compare runs/holo-sift runs/holo-disk runs/holo-gt --out runs/holo-compare
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", metavar="DIR", help="run folders holding results.json")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder for table.md, curves.png, compare.json")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.eval.report import compare_runs

    compare_runs(args.runs, args.out)
    print((Path(args.out) / "table.md").read_text(encoding="utf-8"))
    print(f"wrote {Path(args.out) / 'table.md'}, curves.png and compare.json")
    return 0
