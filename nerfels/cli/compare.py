"""``nerfels compare``: several evaluation runs in one table and one plot."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_overwrite_argument

NAME = "compare"
HELP = "Overlay evaluation runs: one table row and one curve per run (table.md, curves.png, compare.json)."
EPILOG = """\
Each DIR is the --out folder of a `nerfels eval` run.  When the runs evaluated
different pairs, the table adds a section over the pairs common to all of them.

With --baseline DIR every other run is judged against that run pair by pair, on the
pairs both hold (the baseline's failed pairs left out and counted, a run's failure an
infinite error): nearer on k of n with the exact sign test, the Wilcoxon signed-rank
test, and seeded paired-bootstrap intervals of the ratio and the change of the
medians (a section of table.md, "paired" in compare.json, paired.png).  With
--reference POSES.json every error is measured against that file's pose per pair
(results.json-shaped: pairs with ref, query, status, T_query_ref) instead of the
dataset's truth.  An existing table.md, curves.png, compare.json or paired.png in
--out is kept (exit 1, before any run is read) unless --overwrite.

examples:
  nerfels compare runs/holo-sift runs/holo-disk runs/holo-gt --out runs/holo-compare
  nerfels compare runs/H-pnp runs/H-planar runs/H-nerfels --baseline runs/H-pnp --line 0.75 \\
      --reference runs/pgt/H-ref-poses.json --out runs/H-paired
"""


def _number(cast, ok, want: str, bad_range: str | None = None):
    """An argparse ``type``: ``cast(text)`` where ``ok`` holds, else one line naming the value."""
    def parse(text: str):
        try:
            x = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if not ok(x):
            raise argparse.ArgumentTypeError(f"expected {bad_range or want}, got {text!r}")
        return x
    return parse


_fraction = _number(float, lambda x: 0.0 < x < 1.0, "a number in (0, 1)")
_positive_int = _number(int, lambda x: x >= 1, "a positive whole number")
_positive_float = _number(float, lambda x: 0.0 < x < float("inf"), "a positive number", "a positive finite number")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", metavar="DIR", help="run folders holding results.json")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder for table.md, curves.png, compare.json")
    parser.add_argument("--baseline", metavar="DIR", default=None,
                        help="judge every other run against this run pair by pair (added first if not among DIR)")
    parser.add_argument("--reference", metavar="POSES.json", default=None,
                        help="measure every error against this file's pose per pair instead of the dataset's truth")
    parser.add_argument("--confidence", type=_fraction, default=0.9, help="level of every interval (default 0.9)")
    parser.add_argument("--bootstrap", type=_positive_int, default=2000, metavar="N",
                        help="paired bootstrap draws (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="the bootstrap's seed (default 0)")
    parser.add_argument("--line", type=_positive_float, default=None, metavar="RATIO",
                        help="with --baseline: say whether RATIO (e.g. 0.75) lies below, inside or above each ratio's interval")
    add_overwrite_argument(parser, "--out's table.md, curves.png, compare.json and paired.png")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.errors import ConfigError, keep_existing
    from nerfels.eval.report import COMPARE_FILES, compare_runs

    if args.baseline is None and args.line is not None:
        raise ConfigError("--line needs --baseline (it is read against the paired ratios' intervals)")
    keep_existing("--out", args.out, overwrite=args.overwrite, inside=COMPARE_FILES)
    import sys

    doc = compare_runs(args.runs, args.out, baseline=args.baseline, reference=args.reference, draws=args.bootstrap,
                       seed=args.seed, confidence=args.confidence, line=args.line,
                       overwrite=True)  # kept or not: checked above, before any run was read
    print((Path(args.out) / "table.md").read_text(encoding="utf-8"))
    extra = ", paired.png" if args.baseline is not None else ""
    print(f"wrote {Path(args.out) / 'table.md'}, curves.png{extra} and compare.json")
    if len(doc["runs"]) > 1 and doc["n_common_pairs"] == 0:  # said after the long table too, where it is seen
        print("nerfels compare: note: the runs share no pair; their tables are not comparable", file=sys.stderr)
    return 0
