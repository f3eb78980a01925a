"""``nerfels synth``: write a synthetic RGB-D sequence with exact depth, poses and normals."""

from __future__ import annotations

from nerfels.cli._args import add_overwrite_argument

NAME = "synth"
HELP = "Render a synthetic RGB-D sequence (7-Scenes layout) with exact ground truth."
EPILOG = """\
examples:
  nerfels synth out/room0                       # procedural room, seed 0, 60 frames 640x480
  nerfels synth out/room3 --seed 3 --frames 120
  nerfels synth out/small --width 160 --height 120 --frames 10
  nerfels synth out/room-aa --width 320 --height 240 --supersample 4   # antialiased colour (16 rays a pixel)
  nerfels synth out/bunny --mesh bunny.ply --up y   # orbit round a coloured/textured mesh

The folder reads like 7-Scenes data (`nerfels.data.open_sequence(OUT)`), plus exact
per-frame normals (frame-XXXXXX.normal.npy, camera frame) and scene.json describing how
it was made. An existing non-empty OUT is kept (exit 1, before any rendering) unless
--overwrite (or --force, its older name); with it OUT is replaced only when the new
sequence is complete.
"""


def add_arguments(parser) -> None:
    parser.add_argument("out", metavar="OUT", help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="room layout and trajectory seed (default 0)")
    parser.add_argument("--frames", type=int, default=60, help="frames on the closed trajectory (default 60)")
    parser.add_argument("--width", type=int, default=640, help="image width in pixels (default 640)")
    parser.add_argument("--height", type=int, default=480, help="image height in pixels (default 480)")
    parser.add_argument("--hfov", type=float, default=62.71, help="horizontal field of view in degrees (default 62.71: fx = 525 at 640 px)")
    parser.add_argument("--supersample", type=int, default=1, metavar="N",
                        help="antialias the colour: each pixel the mean of N x N rays on a regular sub-pixel grid "
                             "(box filter); depth and normals stay the pixel centre's ray (default 1: point-sampled)")
    parser.add_argument("--mesh", metavar="FILE", help="render this mesh (.ply/.obj/...) on an orbit instead of a room")
    parser.add_argument("--up", choices=("x", "y", "z"), default="z", help="the mesh's up axis for the orbit (default z)")
    parser.add_argument("--workers", type=int, default=None, help="frames rendered at once (default: one per CPU, at most 4)")
    add_overwrite_argument(parser, "a non-empty OUT (--force: the same, its older name)", "--force")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    import time

    from pathlib import Path

    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.errors import keep_existing

    if Path(args.out).is_dir():  # a file as OUT is the writer's own error (--overwrite does not replace it)
        keep_existing("OUT", args.out, overwrite=args.overwrite)
    config = SynthConfig(seed=args.seed, frames=args.frames, width=args.width, height=args.height,
                         hfov_deg=args.hfov, mesh_up=args.up, supersample=args.supersample)
    start = time.perf_counter()
    out = write_synthetic_sequence(args.out, config, mesh=args.mesh, overwrite=args.overwrite,
                                   progress=not args.quiet, workers=args.workers)
    seconds = time.perf_counter() - start
    if not args.quiet:
        print(f"wrote {config.frames} frames of {config.width}x{config.height} to {out} in {seconds:.1f} s "
              f"({config.frames / seconds:.2f} frames/s, scene building included)")
    return 0
