"""``nerfels truth``: is a sequence's ground truth consistent with its images?"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from nerfels.cli._args import add_overwrite_argument, add_threads_argument, parse_option

NAME = "truth"
HELP = "Check each pair's ground-truth pose against its feature matches, depth-free (and with depth)."
EPILOG = """\
Before you score a method against a sequence's poses, ask whether those poses agree
with the images.  For each pair, from its feature matches (nerfels.eval.truth):

  depth-free (the verdict): the robust Sampson residual of the matches at the file's
    truth and at the matches' own epipolar optimum (rotation + translation direction,
    5 dof), the truth's chi2 against that optimum with its p-value, the rotation
    between the two and the angle between their translation directions; the verdict
    consistent / disputed (chi2 over the 5-dof --level point, 11.07 at 95%) /
    unknown (fewer than --min-matches inliers);
  with depth (where the reference has it): the same against the reprojection
    optimum (PnP's, 6 dof), which reads the reference depth.

The chi2 counts every match as independent evidence.  Real detectors' errors are
not: on an exact synthetic room SIFT reads a median chi2 of 11 and half its pairs
"disputed" (gt matches with independent noise: 5.7, 2 of 20; docs/results.md §3.75),
so read a chi2 in the tens as weak evidence and one in the hundreds (HoloLens holo-22:
median 148, 19 of 19 decided pairs) as a truth the matches reject.  To calibrate your
detector, run nerfels truth on an exact synthetic scene (nerfels synth) with the same
features and pass its summary's epipolar.chi2_scale_to_median as --chi2-scale (SIFT on
the demo room: 2.52, which leaves HoloLens holo-22 18 of 19 disputed).  Inliers
(--inliers): pnp (PnP's RANSAC inliers), truth (depth-free: the matches within
--inlier-px of the truth's epipolar lines), auto (default: pnp where PnP solves the
pair, else truth).

Writes DIR/truth.json (per pair: verdict, n_matches, n_inliers, epipolar {verdict,
reason, n, median_px_truth, median_px_optimum, scale_px, chi2, dof, p, lr, chi2_scale,
r_deg, sigma_r_deg, t_dir_deg}, reprojection {the same, t_cm} or null, T_truth, T_epipolar,
T_reprojection; summary {pairs, counts, epipolar {counts, median_*,
chi2_scale_to_median}, reprojection};
config; dataset; pairs_file) and DIR/truth.png (per pair the median |Sampson| at the
truth against at the optimum, coloured by verdict, and the rotation histogram), both
written atomically at the end.  A non-empty DIR is refused unless --overwrite (or
--force, its older name).  Input errors (a dataset without poses, a frame not in it, a bad pairs row, no matches)
exit 1 with one line and write nothing (a pair without matches among others reads
unknown; none in any pair is the error).  Matches come from --match-cache where it
holds them (the cache nerfels eval writes).

examples:
  nerfels truth ../shared/data/hololens-000 --pairs pairs.csv --match-cache cache/holo-sift --out runs/truth-holo
  nerfels truth out/room0 --ref 10 --query 14 --out runs/truth-room --overwrite
  nerfels truth out/room0 --pairs pairs.csv --features gt --keypoint-noise 0.5 --inliers truth --out runs/t
  nerfels truth ../shared/data/hololens-000 --pairs pairs.csv --chi2-scale 2.52 --out runs/truth-cal   # SIFT calibrated
"""

TRUTH_JSON, TRUTH_PNG = "truth.json", "truth.png"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="sequence folder (with ground-truth poses)")
    parser.add_argument("--pairs", default=None, metavar="PAIRS.csv", help="pairs CSV (nerfels pairs)")
    parser.add_argument("--ref", default=None, metavar="NAME", help="reference frame of one pair (name or index)")
    parser.add_argument("--query", default=None, metavar="NAME", help="query frame of one pair (name or index)")
    parser.add_argument("--features", default="sift", help="feature preset: sift, disk, aliked, gt (default sift)")
    parser.add_argument("--keypoint-noise", type=float, default=0.0, metavar="PX",
                        help="std (pixels) of noise on query keypoints, gt features only (default 0)")
    parser.add_argument("--option", action="append", type=parse_option, default=[], metavar="KEY=VALUE",
                        help="feature or PnP option (repeatable), e.g. --option features_max_keypoints=64")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="base seed of the matches (default 0)")
    parser.add_argument("--match-cache", default=None, metavar="DIR",
                        help="read (and write) each pair's matches in DIR, as nerfels eval does")
    parser.add_argument("--inliers", default="auto", choices=("auto", "pnp", "truth"),
                        help="which matches the checks use (default auto: PnP's inliers where PnP solves the pair, "
                             "else the matches within --inlier-px of the truth's epipolar lines)")
    parser.add_argument("--inlier-px", type=float, default=3.0, metavar="PX",
                        help="the truth selection's Sampson threshold, (0, 50] pixels (default 3)")
    parser.add_argument("--min-matches", type=int, default=15, metavar="N",
                        help="fewer inliers read 'unknown' (default 15, at least 8)")
    parser.add_argument("--level", type=float, default=0.95, metavar="P",
                        help="the chi2 test's level, [0.5, 1) (default 0.95: disputed above the 95%% point)")
    parser.add_argument("--chi2-scale", type=float, default=1.0, metavar="S",
                        help="divide each chi2 by S before the test, [1, 1e6] (default 1): your detector's "
                             "over-dispersion, the summary's chi2_scale_to_median of a run on an exact synthetic "
                             "scene (nerfels synth) with the same features; SIFT on the demo room: 2.52")
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="pairs checked at once (processes, "
                                                                            "default 1)")
    add_threads_argument(parser)
    parser.add_argument("--format", default=None, metavar="F", help="dataset format (default: detect)")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for truth.json and truth.png")
    add_overwrite_argument(parser, "a non-empty DIR's truth.json and truth.png (--force: the same, its older name)",
                           "--force")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _pairs_of(args, seq) -> list[tuple[str, str]]:
    """The pairs asked for, every frame checked (named, with a finite pose) before any
    matching; NerfelsError naming the file, line or flag."""
    from nerfels.data.pairs import read_pairs_csv
    from nerfels.errors import ConfigError
    from nerfels.eval.truth import frame_problem

    if (args.pairs is None) == (args.ref is None and args.query is None):
        raise ConfigError("give either --pairs PAIRS.csv or --ref A --query B")
    if args.pairs is not None:
        rows = read_pairs_csv(args.pairs)
        for k, p in enumerate(rows):
            for name in (p.ref, p.query):
                why = frame_problem(seq, name)
                if why is not None:
                    raise ConfigError(f"{args.pairs}: pair {k + 1} ({p.ref} -> {p.query}): {why}")
        return [(p.ref, p.query) for p in rows]
    if args.ref is None or args.query is None:
        raise ConfigError("--ref and --query go together (one pair)")
    for flag, name in (("--ref", args.ref), ("--query", args.query)):
        why = frame_problem(seq, str(name))
        if why is not None:
            raise ConfigError(f"{flag}: {why}")
    if seq.find_frame(str(args.ref)).name == seq.find_frame(str(args.query)).name:
        raise ConfigError(f"--ref {args.ref} and --query {args.query} are the same frame")
    return [(str(args.ref), str(args.query))]


def _check_out(out: Path, overwrite: bool) -> None:
    from nerfels.atomic import check_writable_folder
    from nerfels.errors import ConfigError, keep_existing

    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder")
    keep_existing("--out", out, overwrite=overwrite, how="pass --overwrite to write truth.json and truth.png there")
    check_writable_folder(out)


_WORKER: dict = {}


def _worker_init(dataset: str, fmt, kwargs: dict, threads: int) -> None:
    from nerfels.data.readers import open_sequence
    from nerfels.numerics import set_threads

    set_threads(threads, "--threads")
    _WORKER.update(seq=open_sequence(dataset, format=fmt), kwargs=kwargs)


def _worker_pair(pair: tuple[str, str]) -> dict:
    from nerfels.eval.truth import check_pairs

    return next(iter(check_pairs(_WORKER["seq"], [pair], **_WORKER["kwargs"]))).to_dict()


def _checked(args, seq, pairs: list[tuple[str, str]], kwargs: dict):
    """Each pair's ``PairTruth.to_dict`` record, in the pairs' order (``--workers``
    processes where more than one)."""
    from nerfels.eval.truth import check_pairs

    if args.workers <= 1 or len(pairs) <= 1:
        for rec in check_pairs(seq, pairs, **kwargs):
            yield rec.to_dict()
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=args.workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_worker_init,
                             initargs=(str(args.dataset), args.format, kwargs, args.threads)) as pool:
        yield from pool.map(_worker_pair, pairs)


def run(args: argparse.Namespace) -> int:
    """An input the user fixes raises ``NerfelsError``: ``nerfels.cli.main`` prints it as one
    line and exits 1, as for every command; nothing is written before the end."""
    from nerfels.atomic import atomic_write
    from nerfels.data.readers import open_sequence
    from nerfels.errors import ConfigError
    from nerfels.eval.truth import TruthConfig, summarise, truth_figure, verdict_text
    from nerfels.jsonio import jsonable, write_json
    from nerfels.numerics import set_threads
    from nerfels.progress import progress

    if not 1 <= args.workers <= 64:
        raise ConfigError(f"--workers must be in 1..64, got {args.workers}")
    if not (math.isfinite(args.keypoint_noise) and 0 <= args.keypoint_noise <= 50):
        raise ConfigError(f"--keypoint-noise must be in [0, 50] pixels, got {args.keypoint_noise!r}")
    config = TruthConfig(inliers=args.inliers, inlier_px=float(args.inlier_px), min_matches=int(args.min_matches),
                         level=float(args.level), chi2_scale=float(args.chi2_scale))
    set_threads(args.threads, "--threads")
    out = Path(args.out)
    seq = open_sequence(args.dataset, format=args.format)
    pairs = _pairs_of(args, seq)
    _check_out(out, args.overwrite)
    options = dict(args.option)
    kwargs = dict(features=args.features, match_cache=args.match_cache, seed=args.seed, options=options,
                  keypoint_noise_px=float(args.keypoint_noise), config=config)

    records = []
    bar = progress(total=len(pairs), desc="truth", unit="pair", disable=args.quiet or len(pairs) == 1)
    n_disputed = 0
    for rec in _checked(args, seq, pairs, kwargs):
        records.append(rec)
        n_disputed += rec["verdict"] == "disputed"
        bar.update(1)
        bar.set_postfix(disputed=n_disputed, refresh=False)
    bar.close()
    empty = [r for r in records if r["n_matches"] == 0]
    if len(empty) == len(records):
        where = (f"pair {records[0]['ref']} -> {records[0]['query']}" if len(records) == 1
                 else f"any of the {len(records)} pairs of {args.pairs}")
        raise ConfigError(f"no feature matches in {where} ({args.features}); nothing to judge the truth by")

    summary = summarise(records)
    doc = jsonable({"dataset": str(Path(args.dataset).resolve()), "pairs_file": args.pairs,
                    "config": {**config.to_dict(), "features": args.features, "options": options, "seed": args.seed,
                               "keypoint_noise_px": args.keypoint_noise, "match_cache": args.match_cache},
                    "summary": summary, "pairs": records})
    fig = truth_figure(doc)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / TRUTH_JSON, doc)
    from nerfels.cli._signals import note_written

    note_written(args, out / TRUTH_JSON)
    with atomic_write(out / TRUTH_PNG, "wb") as f:
        fig.savefig(f, format="png")
    if len(records) == 1:
        print(f"{records[0]['ref']} -> {records[0]['query']}: {verdict_text(records[0])}")
    else:
        for r in records:
            if r["verdict"] != "consistent":
                print(f"{r['ref']} -> {r['query']}: {verdict_text(r)}")
    print(summary_line(summary, config.chi2_scale))
    print(f"wrote {out / TRUTH_JSON} and {out / TRUTH_PNG}")
    return 0


def summary_line(summary: dict, chi2_scale: float = 1.0) -> str:
    """The command's last line: the counts and the medians over the decided pairs (the
    formal chi2; the test's divisor named when ``chi2_scale`` is not 1)."""
    c, e = summary["counts"], summary["epipolar"]

    def f(x, fmt):
        return "–" if x is None else format(x, fmt)

    line = (f"{summary['pairs']} pairs: consistent {c['consistent']}, disputed {c['disputed']}, unknown "
            f"{c['unknown']}; median chi2 {f(e['median_chi2'], '.1f')} on 5 dof"
            + (f" (tested after /{chi2_scale:g})" if chi2_scale != 1.0 else "") + ", the truth "
            f"{f(e['median_r_deg'], '.3f')} deg from the matches' optimum, median |Sampson| "
            f"{f(e['median_median_px_truth'], '.3f')} px at the truth against {f(e['median_median_px_optimum'], '.3f')} "
            f"at the optimum")
    r = summary.get("reprojection")
    if r:
        line += (f"; with depth: disputed {r['counts']['disputed']} of {sum(r['counts'].values())}, median chi2 "
                 f"{f(r['median_chi2'], '.1f')} on 6 dof, {f(r['median_r_deg'], '.3f')} deg / "
                 f"{f(r['median_t_cm'], '.2f')} cm from PnP's optimum")
    return line
