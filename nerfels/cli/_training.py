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


# The shipped models' decoder (issue 21 item 3): cross-view PSNR above the untextured `cpu`
# decoder's in every HoloLens bin (docs/results.md section 2.1: 17.72 / 14.29 / 15.11 dB
# against 13.89 / 13.02 / 13.12) and on the room below 10 degrees.
DEFAULT_PRESET = "textured"
DEFAULT_LR = 5e-4


def preset_name(args: argparse.Namespace, default: str = DEFAULT_PRESET) -> str:
    """``--preset`` of a new run (``default`` when not given: ``textured`` for ``nerfels
    train``; ``train-scene`` passes its own)."""
    return args.preset if args.preset is not None else default


def preset_overrides(args: argparse.Namespace, max_seconds: float | None) -> dict[str, Any]:
    """Config fields a new run takes from the flags: ``lr`` (default 5e-4), ``seed``, ``iters``
    (``--iters``, else effectively unbounded under ``--minutes``, else 20000) and ``batch_rays``
    if given."""
    iters = args.iters if args.iters is not None else (10**9 if max_seconds else DEFAULT_ITERS)
    over = {} if args.batch_rays is None else {"batch_rays": args.batch_rays}
    return {"lr": args.lr if args.lr is not None else DEFAULT_LR, "iters": iters, "seed": args.seed, **over}


def check_output(args: argparse.Namespace, out: Path) -> None:
    """Refuse to replace work: ``out`` must not be a folder, and an existing ``out`` is
    continued only under ``--resume`` and replaced only under ``--overwrite``
    (ConfigError naming the path and both flags).  Called before anything is read."""
    from nerfels.errors import ConfigError

    if args.resume and args.overwrite:
        raise ConfigError("give either --resume or --overwrite, not both")
    if out.is_dir():
        raise ConfigError(f"--out {out} is a folder; give the model file to write, e.g. {out / 'model.pt'}")
    if out.exists() and not (args.resume or args.overwrite):
        raise ConfigError(f"--out {out} exists; pass --resume to continue training it or --overwrite to replace it")
    if not out.parent.is_dir() and out.parent.exists():
        raise ConfigError(f"--out {out}: {out.parent} is not a folder")
    from nerfels.atomic import check_writable_folder

    try:  # a folder to create under a file, or one not writable: said before the mining, not after it
        check_writable_folder(out.parent)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(out)) from None


def check_resumed_flags(args: argparse.Namespace, out: Path, config: Any, preset: str | None) -> None:
    """A resumed run keeps its checkpoint's settings: ``--preset``, ``--lr`` and
    ``--batch-rays`` given and different from the stored ones are a ConfigError naming
    the flag and both values (they would otherwise be ignored while the report said
    otherwise)."""
    from nerfels.errors import ConfigError

    given = [("--preset", args.preset, preset), ("--lr", args.lr, getattr(config, "lr", None)),
             ("--batch-rays", args.batch_rays, getattr(config, "batch_rays", None))]
    for flag, value, stored in given:
        if value is not None and stored is not None and value != stored:
            raise ConfigError(f"{flag} {value} differs from {out}'s {stored}: a resumed run keeps its checkpoint's "
                              f"settings; drop {flag}, or start a new run with --overwrite")


def resume_from(args: argparse.Namespace, out: Path,
                restore: Callable[[Path], tuple[Any, list, str | None]],
                default_preset: str = DEFAULT_PRESET) -> tuple[Any, list, str]:
    """``(trainer, history, preset)``: under ``--resume`` when ``out`` exists,
    ``restore(out)`` (read the checkpoint, check it, rebuild its trainer, its stored preset
    name; then :func:`check_resumed_flags` and :func:`resumed`), else ``(None, [],
    preset_name(args, default_preset))`` (saying so under ``--resume``).  Called before mining or loading
    frames, so a wrong or unsafe file or a refused flag fails before the expensive work."""
    check_output(args, out)
    if not args.resume:
        return None, [], preset_name(args, default_preset)
    if not out.is_file():
        print(f"--resume: {out} does not exist yet, starting a new run")
        return None, [], preset_name(args, default_preset)
    trainer, history, preset = restore(out)
    check_resumed_flags(args, out, trainer.config, preset)
    resumed(trainer, args, out)
    return trainer, history, preset if preset is not None else preset_name(args, default_preset)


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


REPORT_SHARE = 0.10  # of the training's own seconds, for the end-of-run reports
REPORT_MIN_SECONDS = 30.0  # however short the training (`--iters 1`)


class ReportBudget:
    """The time the end-of-training reports may take (issue 21: reports in proportion).

    ``--report-minutes`` when given, else 10% of the training's seconds but at least 30 s.
    Each report asks :meth:`count` how many of its units (held-out crops, cross-view pairs
    per bin) fit its ``share`` of what is left, from the seconds one probe unit took.
    """

    def __init__(self, args: argparse.Namespace, training_seconds: float):
        import time

        minutes = getattr(args, "report_minutes", None)
        self.seconds = 60.0 * minutes if minutes is not None else max(REPORT_MIN_SECONDS,
                                                                      REPORT_SHARE * float(training_seconds))
        self.start = time.monotonic()
        self.capped: dict[str, tuple[int, int]] = {}

    def left(self) -> float:
        import time

        return max(0.0, self.seconds - (time.monotonic() - self.start))

    def count(self, name: str, wanted: int, unit_seconds: float, share: float, least: int = 1) -> int:
        """How many of ``wanted`` units of ``unit_seconds`` each fit ``share`` of the time
        left (at least ``least``); a cut is remembered for :meth:`summary`."""
        fit = int(share * self.left() / max(unit_seconds, 1e-6))
        n = int(min(wanted, max(least, fit)))
        if n < wanted:
            self.capped[name] = (n, wanted)
        else:
            self.capped.pop(name, None)
        return n

    def to_dict(self) -> dict:
        return {"budget_s": round(self.seconds, 1), "seconds": round(self.seconds - self.left(), 1),
                "capped": {k: {"used": n, "asked": w} for k, (n, w) in self.capped.items()}}

    def summary(self) -> str | None:
        """One line naming what was cut to fit, or None."""
        if not self.capped:
            return None
        cuts = ", ".join(f"{n} of {w} {name}" for name, (n, w) in self.capped.items())
        return f"reports cut to fit {self.seconds:.0f} s: {cuts} (--report-minutes to change)"


def write_report(path: Path, report: dict) -> None:
    """``report`` as indented strict JSON at ``path``, atomically (numpy values as
    numbers, NaN -- e.g. the PSNR of no held-out crops -- as null)."""
    from nerfels.jsonio import write_json

    write_json(path, report, indent=2)
