"""The mining flags ``nerfels mine`` and ``nerfels train`` share (not a subcommand: the
leading underscore keeps it out of discovery): every threshold a mining error names can
be set from either command line."""

from __future__ import annotations

import argparse


def add_mining_arguments(parser: argparse.ArgumentParser) -> None:
    """The :class:`nerfels.mining.MiningConfig` fields settable from the command line
    (``--features``, ``--format``, ``--max-frames``, ``--quiet`` stay with each command)."""
    g = parser.add_argument_group("mining")
    g.add_argument("--max-keypoints", type=int, default=None, metavar="K", help="keypoints per frame (preset default)")
    g.add_argument("--crop-size", type=int, default=None, metavar="S", help="crop side in pixels (default 32; paper 80)")
    g.add_argument("--max-nerfels", type=int, default=None, metavar="N", help="cap on Nerfels (default 256; 0: no cap)")
    g.add_argument("--max-crops", type=int, default=None, metavar="N", help="cap on crops per Nerfel (default 24; 0: no cap)")
    g.add_argument("--radius", type=float, default=None, metavar="M", help="sphere radius r_s in metres (default 0.3)")
    g.add_argument("--target-fraction", type=float, default=None, metavar="F",
                   help="choose t_f so that this fraction of 3D keypoints pass (default 0.2)")
    g.add_argument("--t-f", type=int, default=None, metavar="T", help="fixed t_f instead of --target-fraction")
    g.add_argument("--min-view-angle", type=float, default=None, metavar="DEG",
                   help="least largest angle between two viewing rays of a Nerfel's keypoint (default 10)")
    g.add_argument("--min-spacing", type=float, default=None, metavar="M", help="metres between Nerfels (default 0.15)")


def mining_config_from_args(args: argparse.Namespace, paper: bool = False, seed: int | None = None):
    """The :class:`MiningConfig` the arguments describe (preset ``paper`` or ``cpu``);
    ConfigError when both ``--t-f`` and ``--target-fraction`` are given."""
    from nerfels.errors import ConfigError
    from nerfels.mining import MiningConfig

    if args.t_f is not None and args.target_fraction is not None:
        raise ConfigError("give either --t-f or --target-fraction, not both")
    over: dict = {"features": args.features}
    if args.max_keypoints is not None:
        over["feature_options"] = {"max_keypoints": args.max_keypoints}
    simple = {"crop_size": args.crop_size, "radius": args.radius, "min_spacing": args.min_spacing, "seed": seed,
              "min_view_angle_deg": args.min_view_angle}
    over.update({k: v for k, v in simple.items() if v is not None})
    if args.max_nerfels is not None:
        over["max_nerfels"] = args.max_nerfels or None
    if args.max_crops is not None:
        over["max_crops_per_nerfel"] = args.max_crops or None
    if args.t_f is not None:
        over.update(t_f=args.t_f, target_fraction=None)
    elif args.target_fraction is not None:
        over["target_fraction"] = args.target_fraction
    return MiningConfig.preset("paper" if paper else "cpu", **over)
