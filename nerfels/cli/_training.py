"""Pieces shared by the training subcommands ``train`` and ``train-scene`` (not a
subcommand: the leading underscore keeps it out of discovery).

Both take ``--iters``, ``--minutes``, ``--threads``, ``--resume``, ``--preset``, ``--lr``,
``--batch-rays`` and ``--seed``; with neither ``--iters`` nor ``--minutes`` a run is 20000
steps, with ``--minutes`` alone the learning rate decays over the time.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any, Callable

DEFAULT_ITERS = 20000


def run_limits(args: argparse.Namespace) -> float | None:
    """Check ``--iters``, ``--minutes``, ``--report-minutes``, ``--threads`` (ConfigError naming the flag), set
    the thread count (``numerics.set_threads``); returns the time limit in seconds (None
    without ``--minutes``)."""
    from nerfels.errors import ConfigError
    from nerfels.numerics import set_threads

    if args.iters is not None and args.iters < 1:
        raise ConfigError(f"--iters must be >= 1, got {args.iters}")
    if args.minutes is not None and not args.minutes > 0:
        raise ConfigError(f"--minutes must be > 0, got {args.minutes}")
    report = getattr(args, "report_minutes", None)  # nerfels train's only
    if report is not None and not 0 < report < math.inf:
        raise ConfigError(f"--report-minutes must be a number of minutes > 0, got {report} (leave it out to score "
                          f"every held-out crop and cross-view pair asked for)")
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
    Ctrl-C writes a checkpoint before it ends the run (the run's one interrupted line names
    it: ``nerfels.cli.kept_text``).  Returns the ``FitResult``."""
    from nerfels.cli._signals import note_written
    from nerfels.train.autodecoder import fit

    max_iters = args.iters if args.iters is not None else (None if max_seconds else trainer.config.iters)
    try:
        return fit(trainer, data, max_iters=max_iters, max_seconds=max_seconds, observers=[observer],
                   progress=progress)
    except KeyboardInterrupt:
        checkpoint()
        note_written(args, f"the checkpoint at iteration {trainer.iteration} in {out} (continue with --resume)")
        raise


class ReportBudget:
    """What the end-of-training reports score: every unit the flags ask for
    (``--final-val-crops`` held-out crops, ``--strip`` crops, ``--cross-view`` pairs per
    baseline bin) unless ``--report-minutes`` gives them a wall-clock budget.

    Counts, not the clock, decide by default, so two trainings of the same model report the
    same figures however loaded the machine was (session 18: a budget of 10% of the
    training's seconds scored 184 of 512 held-out crops under load, and arms could be
    compared only with the same ``--report-minutes``).  With a budget, each report asks
    :meth:`count` how many of its units fit its ``share`` of what is left, from the seconds
    one probe unit took, and scores that many *first* units of a fixed order
    (``nerfels.train.validate.first_rows``, ``held_out_pairs(take=)``): a cut scores a
    subset of the full report, and two budgets that both fit everything score the same.
    ``scored`` records what every report scored (model.json ``reports.scored``).
    """

    def __init__(self, args: argparse.Namespace, training_seconds: float | None = None):
        import time

        minutes = getattr(args, "report_minutes", None)
        self.seconds: float | None = None if minutes is None else 60.0 * float(minutes)
        self.start = time.monotonic()
        self.capped: dict[str, tuple[int, int]] = {}
        self.scored: dict[str, tuple[int, int]] = {}

    @property
    def limited(self) -> bool:
        """True when ``--report-minutes`` set a wall-clock budget."""
        return self.seconds is not None

    def elapsed(self) -> float:
        import time

        return time.monotonic() - self.start

    def left(self) -> float:
        return math.inf if self.seconds is None else max(0.0, self.seconds - self.elapsed())

    def count(self, name: str, wanted: int, unit_seconds: float, share: float, least: int = 1) -> int:
        """How many of ``wanted`` units to score: all of them without a budget, else as many
        of ``unit_seconds`` each as fit ``share`` of the time left (at least ``least``);
        remembered in ``scored`` (and a cut in ``capped``, for :meth:`summary`)."""
        if self.seconds is None:
            n = int(wanted)
        else:
            fit = int(share * self.left() / max(unit_seconds, 1e-6))
            n = int(min(wanted, max(least, fit)))
        self.scored[name] = (n, int(wanted))
        if n < wanted:
            self.capped[name] = (n, int(wanted))
        else:
            self.capped.pop(name, None)
        return n

    def to_dict(self) -> dict:
        return {"budget_s": None if self.seconds is None else round(self.seconds, 1),
                "seconds": round(self.elapsed(), 1),
                "scored": {k: {"used": n, "asked": w} for k, (n, w) in self.scored.items()},
                "capped": {k: {"used": n, "asked": w} for k, (n, w) in self.capped.items()}}

    def summary(self) -> str | None:
        """One line naming what was cut to fit, or None."""
        if not self.capped:
            return None
        cuts = ", ".join(f"{n} of {w} {name}" for name, (n, w) in self.capped.items())
        return f"reports cut to fit {self.seconds:.0f} s: {cuts} (--report-minutes to change)"


def scored_counts(report: dict) -> dict[str, int | None]:
    """How many units a model.json's reports scored, read from the reports themselves so
    that a file of any age answers: ``held-out crops`` (the val PSNR's:
    ``validation.nerfel.n_crops``), ``cross-view pairs`` (over every bin: the sum of
    ``cross_view_psnr.n``; 0 when it was skipped) and ``strip crops`` (``strip.rows``; 0
    when none).  A file from before session 19 may hold fewer than its flags asked
    (a budget of wall-clock seconds cut them); since then ``reports.scored`` also says
    how many were asked."""
    val = ((report.get("validation") or {}).get("nerfel") or {}).get("n_crops")
    cross = report.get("cross_view_psnr")
    strip = report.get("strip")
    return {"held-out crops": None if val is None else int(val),
            "cross-view pairs": int(sum(cross["n"])) if isinstance(cross, dict) and isinstance(cross.get("n"), list)
            else 0,
            "strip crops": len(strip["rows"]) if isinstance(strip, dict) and isinstance(strip.get("rows"), list) else 0}


def write_report(path: Path, report: dict) -> None:
    """``report`` as indented strict JSON at ``path``, atomically (numpy values as
    numbers, NaN -- e.g. the PSNR of no held-out crops -- as null)."""
    from nerfels.jsonio import write_json

    write_json(path, report, indent=2)
