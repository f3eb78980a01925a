"""``nerfels bench``: measure the speed targets on this machine, JSON out."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_overwrite_argument, add_threads_argument, model_arg

NAME = "bench"
HELP = "Run speed benchmarks (synthesis, pairs, features, PnP, rendering) and write JSON."
EPILOG = """examples:
  nerfels bench                                 # all benchmarks, JSON to stdout
  nerfels bench synth pairs --out bench.json    # a subset, to a file
  nerfels bench features --dataset ../shared/data/hololens-000
  nerfels bench view --dataset ../shared/data/hololens-000 --out view.json   # the viewer's start and redraw
  nerfels bench view --dataset ../shared/data/hololens-000 --model assets/models/hololens-000/model.pt \\
      --ref 00011 --query 00015 --repeats 2   # + its Run against solve on that pair, and under a flood
  nerfels bench pair --dataset ../shared/data/hololens-000 --model assets/models/hololens-000/model.pt \\
      --pairs 5 --out pair.json     # whole nerfels pairs: defaults, a re-run, the paper preset
  nerfels bench --list
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("names", nargs="*", help="benchmarks to run (default: all; see --list)")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    p.add_argument("--dataset", help="an RGB-D sequence for the benchmarks that use frames "
                                     "(default: a small synthetic scene rendered on the fly)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per measurement; the best is kept (default 3)")
    p.add_argument("--model", type=model_arg, metavar="MODEL.pt",
                   help="a trained model of --dataset (or a shipped model's name), for `pair` (default: the demo's; "
                        "needed with --dataset)")
    p.add_argument("--pairs", type=int, default=5, metavar="N", help="pairs of the sequence `pair` solves (default 5)")
    p.add_argument("--ref", metavar="NAME", help="reference frame of the one pair `view` runs (with --query; "
                                                 "default frames 0 and 4, or the demo's pair)")
    p.add_argument("--query", metavar="NAME", help="query frame of that pair (with --ref)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="`pair`: a nerfels method option of the configuration measured in place of the defaults "
                        "(repeatable; a candidate for new defaults, beside the paper preset)")
    add_threads_argument(p, "torch and OpenCV threads while the benchmarks run (default 1, as `nerfels eval`; recorded in the JSON)")
    p.add_argument("--out", help="write the JSON here (atomically) instead of stdout")
    add_overwrite_argument(p, "the --out JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _options(pairs: list[str]) -> dict:
    from nerfels.errors import ConfigError

    out = {}
    for item in pairs:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--option {item!r}: expected KEY=VALUE")
        out[key] = value
    return out


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.bench import available_benchmarks, run_benchmarks
    from nerfels.jsonio import dumps

    from nerfels.errors import ConfigError

    benchmarks = available_benchmarks()
    if (args.ref is None) != (args.query is None):
        raise ConfigError("--ref and --query go together")
    if args.out and not args.list:
        from nerfels.errors import keep_existing

        keep_existing("--out", args.out, overwrite=args.overwrite)  # before minutes of benchmarks
    if args.list:
        for name, fn in benchmarks.items():
            print(f"{name:13s} {(fn.__doc__ or '').splitlines()[0]}")
        return 0
    result = run_benchmarks(args.names or list(benchmarks), dataset=Path(args.dataset) if args.dataset else None,
                            repeats=args.repeats, progress=not args.quiet,
                            model=Path(args.model) if args.model else None, pairs=args.pairs,
                            pair=None if args.ref is None else (args.ref, args.query),
                            threads=args.threads, options=_options(args.option))
    if args.out:
        from nerfels.jsonio import write_json

        write_json(args.out, result)
        print(f"wrote {args.out}")
    else:
        print(dumps(result, indent=2))
    return 0
