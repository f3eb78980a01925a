"""``nerfels demo``: the main job on the embedded default, end to end on the CPU.

Until the Nerfels solver and the viewer land (issues 5 and 6) the demo runs the most
complete pipeline that exists: render the default synthetic scene, select pairs by
overlap, evaluate PnP with ground-truth matches at the paper's keypoint-noise levels
and with SIFT, and overlay the runs in one table and one error-curve figure.
Every stage is cached on disk, so a second run only re-reads results.
"""

from __future__ import annotations

import argparse

NAME = "demo"
HELP = "Run the main job on the embedded default synthetic scene (PnP baselines for now)."
EPILOG = """examples:
  nerfels demo                      # writes runs/demo/{scene,pairs.csv,pnp-*,compare}
  nerfels demo --out /tmp/demo --frames 30 --max-pairs 10
"""

# The paper's synthetic experiment perturbs ground-truth matches by these std devs (px).
NOISE_LEVELS_PX = (0.0, 1.0, 2.0, 4.0, 8.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    p.add_argument("--seed", type=int, default=0, help="scene and evaluation seed (default: 0)")
    p.add_argument("--frames", type=int, default=40, help="frames of the synthetic scene (default: 40)")
    p.add_argument("--max-pairs", type=int, default=30, help="pairs to evaluate (default: 30)")
    p.add_argument("--workers", type=int, default=1, help="evaluation processes (default: 1)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nerfels.data import open_sequence
    from nerfels.data.pairs import find_pairs, read_pairs_csv, write_pairs_csv
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.eval.harness import run_evaluation
    from nerfels.eval.report import compare_runs
    from nerfels.methods import MethodContext

    out = Path(args.out)
    scene = out / "scene"
    if not (scene / "scene.json").exists():
        write_synthetic_sequence(scene, SynthConfig(seed=args.seed, frames=args.frames))
    seq = open_sequence(scene)

    pairs_csv = out / "pairs.csv"
    if not pairs_csv.exists():
        pairs = find_pairs(seq, stride=1, min_overlap=0.4, max_overlap=0.8, max_pairs=args.max_pairs, seed=args.seed)
        write_pairs_csv(pairs_csv, pairs)
    n_pairs = len(read_pairs_csv(pairs_csv))
    print(f"{n_pairs} pairs with 40-80% overlap in {pairs_csv}")

    runs = []
    for noise in NOISE_LEVELS_PX:
        run_dir = out / f"pnp-gt-noise{noise:g}"
        ctx = MethodContext(features="gt", keypoint_noise_px=noise, seed=args.seed)
        run_evaluation(scene, pairs_csv, "pnp", ctx, run_dir, workers=args.workers)
        runs.append(run_dir)
    run_dir = out / "pnp-sift"
    run_evaluation(scene, pairs_csv, "pnp", MethodContext(features="sift", seed=args.seed), run_dir, workers=args.workers)
    runs.append(run_dir)

    compare_runs(runs, out / "compare")
    print((out / "compare" / "table.md").read_text())
    print(f"curves: {out / 'compare' / 'curves.png'}")
    return 0
