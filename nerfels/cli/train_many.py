"""``nerfels train-many``: one decoder (or scene NeRF) per scene of a collection, as Ray tasks."""

from __future__ import annotations

import argparse

from nerfels.cli._args import add_threads_argument, device_arg
from nerfels.cli._ray import add_ray_arguments, ray_options

NAME = "train-many"
HELP = "Train one decoder per scene of a collection (or one scene NeRF, --scene-nerf), optionally as Ray tasks."
EPILOG = """\
Each scene of COLLECTION (a folder of sequences, see `nerfels info`) is trained by the
`train` command (`train-scene` with --scene-nerf) into OUT/SCENE/model.pt (scene_nerf.pt)
with its report beside it (model.json / scene_nerf.json) and its log (train.log).  A
scene whose report exists is done and skipped; any other resumes from its checkpoint
(--resume is always passed), so rerunning the same command continues an interrupted
run scene by scene.  At the end OUT/summary.md and OUT/summary.json list every
scene's report.  Without --ray the scenes train one after another in this process;
with --ray each scene is a Ray task with --ray-cpus-per-task / --ray-gpus-per-task
(a task whose worker dies is rerun from its last checkpoint --ray-retries times).
Evaluate with `nerfels eval COLLECTION --model OUT/{scene}/model.pt ...`.

examples:
  nerfels train-many scans_test/ --out runs/many --minutes 10 --ray
  nerfels train-many scans_test/ --out runs/many --iters 20000 --ray auto --ray-gpus-per-task 1 --device cuda
  nerfels train-many synth-scenes/ --out runs/many-scene --scene-nerf --iters 2000 --train-args "--downsample 4"
"""

SUMMARY_FIELDS = {
    "train": ("iters", "seconds", "n_nerfels", "val_psnr", "train_psnr"),
    "train-scene": ("iters", "seconds", "val_psnr", "mean_colour_psnr", "val_depth_l1_m"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="COLLECTION", help="a folder of sequences (one or two levels down)")
    parser.add_argument("--out", required=True, metavar="DIR", help="OUT/SCENE/model.pt per scene, summary.md")
    parser.add_argument("--scene-nerf", action="store_true", help="train full-scene NeRFs (iNeRF's baseline) instead")
    parser.add_argument("--preset", choices=("cpu", "paper"), default="cpu", help="preset (default cpu)")
    parser.add_argument("--iters", type=int, default=None, metavar="N", help="steps per scene (as train's --iters)")
    parser.add_argument("--minutes", type=float, default=None, metavar="M", help="minutes per scene")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help="only the first N frames per scene")
    parser.add_argument("--batch-rays", type=int, default=None, metavar="B", help="rays per step")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed of every scene's training")
    add_threads_argument(parser, "torch threads per scene (default 1)")
    parser.add_argument("--device", default=None, help="torch device of each scene's training (train's and "
                        "train-scene's --device)")
    parser.add_argument("--train-args", default="", metavar="ARGS",
                        help="more flags for each scene's train / train-scene command, as one string")
    parser.add_argument("--scenes", nargs="+", default=None, metavar="SCENE", help="train only these scenes")
    add_ray_arguments(parser)


def scene_argv(args: argparse.Namespace, command: str, scene, out) -> list[str]:
    """The ``train`` / ``train-scene`` command line of one scene (always ``--resume``)."""
    argv = [command, str(scene.path), "--out", str(out), "--format", scene.format, "--preset", args.preset,
            "--seed", str(args.seed), "--threads", str(args.threads), "--resume", "--quiet"]
    for flag, value in (("--iters", args.iters), ("--minutes", args.minutes), ("--max-frames", args.max_frames),
                        ("--batch-rays", args.batch_rays)):
        if value is not None:
            argv += [flag, str(value)]
    if args.device is not None:
        argv += ["--device", args.device]
    return argv + split_train_args(args.train_args)


def split_train_args(text: str) -> list[str]:
    """``--train-args`` as argv words; ConfigError naming the flag when it does not split
    (an unterminated quote)."""
    import shlex

    from nerfels.errors import ConfigError

    try:
        return shlex.split(text)
    except ValueError as exc:
        raise ConfigError(f"--train-args {text!r}: {exc}") from None


def train_scene(argv: list[str], log: str) -> tuple[str, str]:
    """Run one scene's training command, its output to ``log``; ``("ok", "")`` or
    ``("failed", reason)``.  Also the body of each Ray task: it parses argv with the
    console script's own parser and runs the command (no signal handlers installed, so
    it runs in any thread)."""
    import contextlib
    import traceback

    from nerfels.cli import build_parser
    from nerfels.errors import NerfelsError

    with open(log, "a", encoding="utf-8") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        try:
            args = build_parser().parse_args(argv)
            status = int(args._run(args) or 0)
            return ("ok", "") if status == 0 else ("failed", f"exit status {status} (see {log})")
        except NerfelsError as exc:
            print(f"error: {exc}")
            return "failed", str(exc)
        except SystemExit as exc:  # argparse refused a --train-args flag
            return "failed", f"bad arguments for {argv[0]} (exit {exc.code}; see {log})"
        except Exception as exc:  # noqa: BLE001 - one scene's bug must not end the others
            traceback.print_exc()
            return "failed", f"{type(exc).__name__}: {exc}"


def kept(args: argparse.Namespace) -> str:
    """What an interrupted run kept: each finished scene's model and report, each
    interrupted scene's checkpoint (its ``nerfels train`` got the signal too), and the
    summaries, written in ``run``'s ``finally``."""
    from pathlib import Path

    out = Path(args.out)
    done = sorted(p.parent.name for p in out.glob("*/*.json") if p.name in ("model.json", "scene_nerf.json"))
    return (f"kept {len(done)} finished scenes under {out} and {out / 'summary.md'}; rerun the same command to "
            f"continue (every scene resumes from its checkpoint)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.data.collection import find_collection
    from nerfels.errors import ConfigError
    from nerfels.train.checkpoint import file_report_mismatch

    if args.device is not None:
        args.device = device_arg(args)  # once here, not as a failure of every scene
    split_train_args(args.train_args)  # and a bad --train-args before any scene folder is made
    collection = find_collection(args.dataset)
    if collection is None:
        raise ConfigError(f"{args.dataset} is a single sequence: train it with `nerfels train` "
                          f"(train-many takes a folder of sequences)")
    scenes = [collection[name] for name in args.scenes] if args.scenes else list(collection.scenes)
    command = "train-scene" if args.scene_nerf else "train"
    model_name = "scene_nerf.pt" if args.scene_nerf else "model.pt"
    out_dir = Path(args.out)
    jobs, status = [], {}
    for scene in scenes:
        out = out_dir / scene.name / model_name
        if out.with_suffix(".json").is_file() and out.is_file() and file_report_mismatch(out) is None:
            status[scene.name] = ("done", "report exists: skipped")
            continue
        out.parent.mkdir(parents=True, exist_ok=True)
        jobs.append((scene.name, scene_argv(args, command, scene, out), str(out.parent / "train.log")))
    print(f"{len(scenes)} scenes: {len(scenes) - len(jobs)} done before, {len(jobs)} to train ({command})")

    ray = ray_options(args)
    try:
        if ray is None:
            for name, argv, log in jobs:
                status[name] = train_scene(argv, log)
                print(f"{name}: {status[name][0]} {status[name][1]}".rstrip())
        elif jobs:
            _run_ray(jobs, ray, status)
    finally:
        _write_summary(out_dir, scenes, model_name, command, status)
    failed = [n for n, (s, _) in status.items() if s == "failed"]
    print(f"wrote {out_dir / 'summary.md'} and summary.json ({len(failed)} of {len(scenes)} scenes failed)")
    return 1 if failed else 0


def _run_ray(jobs: list, options, status: dict) -> None:
    """Each scene's training as a Ray task; records each outcome as it arrives."""
    from nerfels.eval.ray_backend import ray_session, tasks_as_completed

    with ray_session(options) as ray:
        task = ray.remote(num_cpus=options.cpus_per_task, num_gpus=options.gpus_per_task,
                          max_retries=options.max_retries, retry_exceptions=False)(train_scene)
        pending = {task.remote(argv, log): name for name, argv, log in jobs}
        with tasks_as_completed(ray, pending) as finished:
            for name, ref in finished:
                try:
                    status[name] = ray.get(ref)
                except ray.exceptions.RayError as exc:  # its worker died every time
                    status[name] = ("failed", f"Ray task lost: {type(exc).__name__}")
                print(f"{name}: {status[name][0]} {status[name][1]}".rstrip())


def _read_report(path) -> dict | None:
    """A scene's training report, or None when it is missing or not a JSON object (a
    corrupt report is a failed scene in the summary, not a traceback)."""
    import json

    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) else None


def _write_summary(out_dir, scenes, model_name: str, command: str, status: dict) -> None:
    """``summary.json`` (each scene's status and report) and ``summary.md`` (a table of the
    reports' main numbers), atomically; a scene whose model or report is missing or
    unreadable is marked failed in ``status`` too."""
    from nerfels.atomic import atomic_write
    from nerfels.jsonio import write_json
    from nerfels.train.checkpoint import file_report_mismatch

    rows = []
    for scene in scenes:
        report_path = out_dir / scene.name / model_name.replace(".pt", ".json")
        report, state, reason = _read_report(report_path), *status.get(scene.name, ("not run", ""))
        if state in ("done", "ok") and not (out_dir / scene.name / model_name).is_file():
            state, reason = "failed", f"{model_name} missing beside its report"
        elif state in ("done", "ok") and report is None:
            state, reason = "failed", f"{report_path.name} unreadable (not a JSON object)"
        elif state in ("done", "ok") and (problem := file_report_mismatch(out_dir / scene.name / model_name)):
            state, reason = "failed", f"{report_path.name} {problem}"
        if state == "failed":
            status[scene.name] = (state, reason)
        rows.append({"scene": scene.name, "status": state, "reason": reason,
                     "model": str(out_dir / scene.name / model_name) if report else None,
                     **{k: (report or {}).get(k) for k in SUMMARY_FIELDS[command]}})
    write_json(out_dir / "summary.json", {"command": command, "scenes": rows}, indent=2)
    fields = SUMMARY_FIELDS[command]
    lines = [f"# {command} over {len(rows)} scenes", "", "| scene | status | " + " | ".join(fields) + " |",
             "|" + "---|" * (2 + len(fields))]
    for r in rows:
        cells = ["–" if r[k] is None else (f"{r[k]:.3f}" if isinstance(r[k], float) else str(r[k])) for k in fields]
        lines.append(f"| {r['scene']} | {r['status']} | " + " | ".join(cells) + " |")
    with atomic_write(out_dir / "summary.md") as f:
        f.write("\n".join(lines) + "\n")
