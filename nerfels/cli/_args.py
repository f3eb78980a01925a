"""Argument helpers shared by several subcommands (not a subcommand: the leading
underscore keeps it out of discovery)."""

from __future__ import annotations

import argparse


def parse_option(text: str) -> tuple[str, str]:
    """argparse ``type=`` for ``--option KEY=VALUE``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, found {text!r}")
    return key.strip(), value.strip()


def add_overwrite_argument(parser: argparse.ArgumentParser, what: str, *aliases: str) -> None:
    """``--overwrite`` (``args.overwrite``; ``aliases``, e.g. an older ``--force``, set the same
    flag): replace ``what`` where it exists, which is kept without it
    (``nerfels.errors.keep_existing``, STYLE principle 20)."""
    parser.add_argument("--overwrite", *aliases, action="store_true", dest="overwrite",
                        help=f"replace {what} where it exists (without it an existing one is kept: exit 1)")


def add_no_reprojection(parser: argparse.ArgumentParser) -> None:
    """``--no-reprojection`` (read back by :func:`option_dict`)."""
    parser.add_argument("--no-reprojection", action="store_true",
                        help="photometric term only in the joint optimisation (the paper's ablation); the same as "
                             "--option reprojection=false, for the refining methods")


def option_dict(args: argparse.Namespace) -> dict[str, str]:
    """``--option KEY=VALUE`` pairs as a dict, with ``--no-reprojection`` (where the
    subcommand has it) as ``reprojection=false``; ConfigError when both say otherwise."""
    from nerfels.errors import ConfigError

    options = dict(args.option)
    if getattr(args, "no_reprojection", False):
        if options.get("reprojection", "false").strip().lower() not in ("0", "false", "no", "off"):
            raise ConfigError(f"--no-reprojection contradicts --option reprojection={options['reprojection']}")
        options["reprojection"] = "false"
    return options


def add_threads_argument(parser: argparse.ArgumentParser, help: str = "torch threads (default 1)") -> None:
    """``--threads`` (default 1; set by ``nerfels.numerics.set_threads(args.threads, "--threads")``)."""
    parser.add_argument("--threads", type=int, default=1, metavar="T", help=help)


def add_cache_arguments(parser: argparse.ArgumentParser) -> None:
    """``--match-cache DIR`` and ``--inversion-cache DIR`` (default: none), the stores
    ``nerfels eval`` and ``nerfels diagnose`` reuse across runs."""
    parser.add_argument("--match-cache", default=None, metavar="DIR",
                        help="cache each pair's feature matches in DIR (one npz per pair, keyed by a hash of the "
                             "preset, its options, both frames and the seed) and reuse them in later runs of any "
                             "method; results are identical to uncached runs up to timings")
    parser.add_argument("--inversion-cache", default=None, metavar="DIR",
                        help="keep the nerfels method's inverted Nerfels in DIR (one npz per Nerfel, keyed by a hash "
                             "of its reference crop, the inversion config and the model's state) and reuse them in "
                             "later runs, e.g. with another refinement option; results are identical up to timings")


def add_training_arguments(parser: argparse.ArgumentParser, batch_rays_help: str, max_frames_help: str, *,
                           seeds: str, checkpoint_minutes: float) -> None:
    """The schedule and run flags ``nerfels train`` and ``nerfels train-scene`` share:
    ``--iters``, ``--minutes``, ``--resume``, ``--overwrite``, ``--format``,
    ``--max-frames``, ``--batch-rays``, ``--lr``, ``--seed`` (of ``seeds``),
    ``--checkpoint-minutes`` (default ``checkpoint_minutes``), ``--val-minutes``,
    ``--threads``, ``--quiet``."""
    parser.add_argument("--iters", type=int, default=None, metavar="N", help="total training steps (default 20000 "
                        "unless --minutes is given); also the length of the learning-rate schedule")
    parser.add_argument("--minutes", type=float, default=None, metavar="M", help="stop after M minutes of training "
                        "(with no --iters the learning rate decays over this time)")
    parser.add_argument("--resume", action="store_true", help="continue from --out's optimiser state and iteration")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out (refused without it)")
    parser.add_argument("--format", default=None, help="dataset format (default: detect)")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help=max_frames_help)
    parser.add_argument("--batch-rays", type=int, default=None, metavar="B", help=batch_rays_help)
    parser.add_argument("--lr", type=float, default=None, help="initial learning rate (default 5e-4)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help=f"seed of {seeds}")
    parser.add_argument("--checkpoint-minutes", type=float, default=checkpoint_minutes, metavar="M",
                        help=f"checkpoint every M minutes (default {checkpoint_minutes:g})")
    parser.add_argument("--val-minutes", type=float, default=2.0, metavar="M", help="validate every M minutes (default 2)")
    add_threads_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


# What --device moves in the commands that solve pairs (solve, eval).
METHOD_DEVICE = ("the trained model of nerfels, nerfels-known and inerf is evaluated there (inversion, baking, "
                 "rendering); features, PnP and the pose solver stay on the CPU")


def add_device_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--device`` (default cpu; read back, checked, by :func:`device_arg`); ``what``
    says what runs there."""
    parser.add_argument("--device", default="cpu", metavar="DEVICE",
                        help=f"torch device: cpu (default), cuda, cuda:N or mps; {what}")


def device_arg(args: argparse.Namespace) -> str:
    """``--device`` checked (``nerfels.render.device.check_device``: a one-line ConfigError
    naming the flag and the value when this torch cannot use it), as ``"cpu"`` or the
    device's name.  Each command calls it first, before any mining, loading or solving.
    Under ``--ray ADDRESS`` (a cluster: the tasks run on its nodes, which check it
    where they run) only the name is checked here."""
    from nerfels.cli._ray import LOCAL
    from nerfels.render.device import check_device

    dev = check_device(args.device, "--device", here=getattr(args, "ray", None) in (None, LOCAL))
    return "cpu" if dev.type == "cpu" else str(dev)


def model_arg(text: str) -> str:
    """``--model``'s value: a path, or the name of a shipped model (``demo``,
    ``hololens-000``, ``7scenes-redkitchen``) where no such path exists, as its file
    (``nerfels.resources.model_file``)."""
    from nerfels.resources import model_file

    return str(model_file(text))


def check_output_file(value: str, flag: str, suffix: str | None = None) -> None:
    """One-line ConfigError naming ``flag`` when the file it names cannot be written: the
    wrong ``suffix``, a folder, or a folder that does not exist; before any solving, so a
    long solve does not end in the error (``record --out``, ``basin --record`` check the same)."""
    from pathlib import Path

    from nerfels.errors import ConfigError

    path = Path(value)
    if suffix is not None and path.suffix != suffix:
        raise ConfigError(f"{flag} must name a {suffix} file, got {value!r}")
    if path.is_dir():
        raise ConfigError(f"{flag} {value}: is a folder; name the {suffix + ' ' if suffix else ''}file to write")
    if path.parent.exists() and not path.parent.is_dir():
        raise ConfigError(f"{flag} {value}: {path.parent} is a file, not a folder")
    if not path.parent.is_dir():
        raise ConfigError(f"{flag} {value}: folder {path.parent} does not exist")


MODEL_HELP = "trained model file, or a shipped model's name: demo, hololens-000, 7scenes-redkitchen"


def add_method_arguments(parser: argparse.ArgumentParser, several_methods: bool = False) -> None:
    """What one pair's method is built from (read back by :func:`method_spec`): ``--model``,
    ``--method``, ``--features``, ``--option``, ``--keypoint-noise``, ``--seed``, ``--start``.  With
    ``several_methods``, ``--method`` repeats (a list, None when not given)."""
    parser.add_argument("--model", default=None, type=model_arg, metavar="MODEL.pt",
                        help=f"{MODEL_HELP} (needed by --method nerfels)")
    if several_methods:
        parser.add_argument("--method", action="append", default=None,
                            help="registered method (repeatable: the runs are compared side by side): nerfels, "
                                 "colour, planar, pnp, ... (default nerfels)")
    else:
        parser.add_argument("--method", default="nerfels", help="registered method: nerfels, colour, planar, pnp, ... "
                                                                "(default nerfels)")
    parser.add_argument("--features", default="sift", help="feature preset: sift, disk, aliked+lightglue, gt "
                                                           "(default sift)")
    parser.add_argument("--option", action="append", type=parse_option, default=[], metavar="KEY=VALUE",
                        help="method option (repeatable), e.g. --option iters=100")
    parser.add_argument("--keypoint-noise", type=float, default=0.0, metavar="PX",
                        help="std (pixels) of noise on query keypoints, gt features only (default 0)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="base seed (default 0)")
    add_start_argument(parser)


def add_start_argument(parser: argparse.ArgumentParser, files: bool = True) -> None:
    """``--start pnp|gt|FILE`` (``MethodContext.start``; with ``files=False`` pnp or gt only:
    the viewer's start dropdown)."""
    if not files:
        parser.add_argument("--start", default="pnp", choices=("pnp", "gt"),
                            help="where a refining method starts: pnp (default, the PnP pose) or gt (the ground "
                                 "truth, projected onto SE(3)); a pose file is for solve, record, eval, basin, "
                                 "diagnose")
        return
    parser.add_argument("--start", default="pnp", metavar="pnp|gt|FILE",
                        help="where a refining method starts: pnp (default, the PnP pose), gt (the ground truth) or "
                             "a pose file: a results.json as nerfels eval writes it (each pair's T_query_ref; a pair "
                             "missing or failed there fails with that reason) or, for one pair, a 4x4 matrix (16 "
                             "numbers of text or JSON); projected onto SE(3); the errors stay against the dataset's "
                             "truth")


def start_arg(args: argparse.Namespace, several_pairs: bool = False) -> str:
    """``--start``'s value: pnp, gt, or a pose file's path, read and checked now
    (``read_start_file``: a one-line ConfigError naming the file and the pair) and
    returned resolved (worker processes and a resumed run find it from anywhere).  With
    ``several_pairs`` (``eval``) a file of one 4x4 matrix is refused: it is one pair's start."""
    from pathlib import Path

    from nerfels.errors import ConfigError
    from nerfels.methods.pnp import read_start_file

    value = getattr(args, "start", "pnp")
    if value in ("pnp", "gt"):
        return value
    start = read_start_file(value)
    if several_pairs and start.matrix is not None:
        raise ConfigError(f"--start {value}: one 4x4 matrix is one pair's start (solve, record, basin, diagnose); "
                          f"an evaluation starts from a results.json's poses")
    return str(Path(value).expanduser().resolve())


def method_spec(args: argparse.Namespace):
    """The ``nerfels.pipeline.MethodSpec`` of :func:`add_method_arguments`' arguments
    (options through :func:`option_dict`; ``--device`` where the command has it)."""
    from pathlib import Path

    from nerfels.methods import MethodContext
    from nerfels.pipeline import MethodSpec

    context = MethodContext(features=args.features, keypoint_noise_px=args.keypoint_noise,
                            model_path=Path(args.model) if args.model else None, seed=args.seed,
                            options=option_dict(args), device=getattr(args, "device", "cpu"),
                            start=start_arg(args))
    return MethodSpec(args.method, context)
