"""``nerfels degrade``: a synthetic sequence with real-data causes planted, the truth kept exact."""

from __future__ import annotations

from nerfels.cli._args import add_overwrite_argument

NAME = "degrade"
HELP = "Copy a `nerfels synth` sequence with exposure, depth noise/edges/shift, blur or rolling shutter planted."
EPILOG = """\
examples:
  nerfels degrade room/ room-exp/ --preset exposure          # HoloLens-sized exposure + white balance
  nerfels degrade room/ room-all/ --preset all               # every cause at once (docs/results.md §3.41)
  nerfels degrade room/ room-reg/ --set depth_shift_px=0.5,2 # depth moved 0.5 px right, 2 px down
  nerfels degrade room/ room-rs/ --set rs_tau=0.1 --set seed=3
  nerfels degrade room/ room-x/ --preset depth-noise --set depth_noise_b=0.001

Presets (merged in order, then each --set overrides):
  exposure         gain_sigma=0.07 wb_sigma=0.04 bias_sigma=0.03 (per frame, log-gains)
  depth-noise      depth_noise_a=0.0014 depth_noise_b=0.00022 depth_quant_m=0.001 (sd = a + b z^2, m)
  depth-edges      edge_px=1 edge_hole_prob=0.5 edge_flying_prob=0.3 (assumed, not measured:
                   HoloLens' holes are no more frequent near depth steps, 26%, than elsewhere, 33%)
  registration     depth_shift_px=0.5,2
  rolling-shutter  rs_tau=0.10 (frames; row v exposed at tau (v - H/2) / H)
  blur             blur_exposure=0.25 (frames; mean of blur_samples=8 renders)
  all              all of the above

Keys: seed, gain_sigma, wb_sigma, bias_sigma, depth_noise_a, depth_noise_b, depth_quant_m,
edge_px, edge_step_rel, edge_hole_prob, edge_flying_prob, depth_shift_px, blur_exposure,
blur_samples, rs_tau (nerfels.data.degrade.DegradeConfig).  Poses, intrinsics, normals and
scene.json are copied unchanged (the exact truth); OUT/degrade.json records the config and
each frame's draws.  Blur and rolling shutter re-render the room rebuilt from scene.json.
An existing non-empty OUT is kept (exit 1, before any frame) unless --overwrite (or
--force, its older name); with it OUT is replaced only when complete.
"""


def add_arguments(parser) -> None:
    parser.add_argument("src", metavar="SRC", help="a `nerfels synth` output folder (the clean sequence)")
    parser.add_argument("out", metavar="OUT", help="output folder")
    parser.add_argument("--preset", action="append", default=[], metavar="NAME",
                        help="a named set of causes (repeatable; see below)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="items",
                        help="one DegradeConfig field (repeatable; overrides the presets)")
    add_overwrite_argument(parser, "a non-empty OUT (--force: the same, its older name)", "--force")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    import time

    from pathlib import Path

    from nerfels.data.degrade import describe, parse_degrade_options, write_degraded_sequence
    from nerfels.errors import keep_existing

    config = parse_degrade_options(args.items, args.preset)
    out = Path(args.out)
    if out.is_dir() and not (Path(args.src).is_dir() and out.resolve() == Path(args.src).resolve()):
        keep_existing("OUT", args.out, overwrite=args.overwrite)  # SRC as OUT, or a file: the writer's own error
    start = time.perf_counter()
    out = write_degraded_sequence(args.src, args.out, config, overwrite=args.overwrite, progress=not args.quiet)
    if not args.quiet:
        causes = "; ".join(describe(config)) or "nothing planted (an identical copy)"
        print(f"wrote {out} in {time.perf_counter() - start:.1f} s: {causes}")
    return 0
