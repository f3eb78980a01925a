"""Pieces shared by the training subcommands ``train`` and ``train-scene`` (not a
subcommand: the leading underscore keeps it out of discovery).

Both take ``--iters``, ``--minutes``, ``--threads``, ``--resume``, ``--preset``, ``--lr``,
``--batch-rays`` and ``--seed``; with neither ``--iters`` nor ``--minutes`` a run is 20000
steps, with ``--minutes`` alone the learning rate decays over the time.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Callable

DEFAULT_ITERS = 20000


def run_limits(args: argparse.Namespace) -> float | None:
    """Check ``--iters``, ``--minutes``, ``--threads`` (ConfigError naming the flag), set
    the thread count (``numerics.set_threads``); returns the time limit in seconds (None
    without ``--minutes``)."""
    from nerfels.errors import ConfigError
    from nerfels.numerics import set_threads

    if args.iters is not None and args.iters < 1:
        raise ConfigError(f"--iters must be >= 1, got {args.iters}")
    if args.minutes is not None and not args.minutes > 0:
        raise ConfigError(f"--minutes must be > 0, got {args.minutes}")
    set_threads(args.threads, "--threads")
    return None if args.minutes is None else 60.0 * args.minutes


def preset_overrides(args: argparse.Namespace, max_seconds: float | None) -> dict[str, Any]:
    """Config fields a new run takes from the flags: ``lr``, ``seed``, ``iters`` (``--iters``,
    else effectively unbounded under ``--minutes``, else 20000) and ``batch_rays`` if given."""
    iters = args.iters if args.iters is not None else (10**9 if max_seconds else DEFAULT_ITERS)
    over = {} if args.batch_rays is None else {"batch_rays": args.batch_rays}
    return {"lr": args.lr, "iters": iters, "seed": args.seed, **over}


def resume_from(args: argparse.Namespace, out: Path,
                restore: Callable[[Path], tuple[Any, list]]) -> tuple[Any, list]:
    """``(trainer, history)``: under ``--resume`` when ``out`` exists, ``restore(out)`` (read
    the checkpoint, check it, rebuild its trainer; then :func:`resumed`), else ``(None, [])``
    (saying so under ``--resume``).  Called before mining or loading frames, so a wrong or
    unsafe file fails before the expensive work."""
    if not args.resume:
        return None, []
    if not out.is_file():
        print(f"--resume: {out} does not exist yet, starting a new run")
        return None, []
    trainer, history = restore(out)
    resumed(trainer, args, out)
    return trainer, history


def resumed(trainer: Any, args: argparse.Namespace, out: Path) -> None:
    """A resumed trainer takes a new ``--iters`` (the schedule's length); says where it stands."""
    if args.iters is not None:
        trainer.config = trainer.config.replace(iters=args.iters)
    print(f"resumed {out} at iteration {trainer.iteration} ({trainer.seconds:.0f} s trained)")


def fit_with_checkpoint(trainer: Any, data: Any, args: argparse.Namespace, max_seconds: float | None,
                        observer: Callable, checkpoint: Callable[[], None], out: Path, progress: bool):
    """``nerfels.train.fit`` to ``--iters`` / ``--minutes`` (else the config's ``iters``);
    Ctrl-C writes a checkpoint before it ends the run.  Returns the ``FitResult``."""
    from nerfels.train.autodecoder import fit

    max_iters = args.iters if args.iters is not None else (None if max_seconds else trainer.config.iters)
    try:
        return fit(trainer, data, max_iters=max_iters, max_seconds=max_seconds, observers=[observer],
                   progress=progress)
    except KeyboardInterrupt:
        checkpoint()
        print(f"interrupted: checkpoint at iteration {trainer.iteration} in {out}; continue with --resume")
        raise


def write_report(path: Path, report: dict) -> None:
    """``report`` as indented strict JSON at ``path``, atomically (numpy values as
    numbers, NaN -- e.g. the PSNR of no held-out crops -- as null)."""
    from nerfels.jsonio import write_json

    write_json(path, report, indent=2)
