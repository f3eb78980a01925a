#!/usr/bin/env python
"""Seconds a pair of ``direct`` (selection + alignment) against ``dense`` (Open3D's
odometry), side by side in one process on one thread, from the PnP poses of an eval run
(docs/results.md §3.11).

Per pair the two run alternately (direct, dense, direct, dense, ...; ``--repeat`` times
each, the minimum kept), so the machine's load hits both alike; the first pair is run
once before timing (imports, first calls).  Prints the medians of wall and CPU seconds
(the CPU time is what a loaded machine inflates least) over the pairs PnP solved
and, with ``--synthetic``, the same on the 320 x 240 synthetic room's frames 0 and 1
from a start 3 cm / 1.5 degrees off.

Usage: python scripts/direct_timing.py DATASET PNP_RUN_DIR [--max-pairs N] [--repeat R]
       [--synthetic] [--option KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _direct(ref, query, T0, config):
    from nerfels.methods.direct import align, pixel_samples

    t0, c0 = time.perf_counter(), time.process_time()
    samples = pixel_samples(ref, config)
    align(ref, query.rgb, query.K, T0, samples, config)
    return time.perf_counter() - t0, time.process_time() - c0


def _dense(ref, query, T0, config):
    from nerfels.methods.dense import refine_dense

    t0, c0 = time.perf_counter(), time.process_time()
    refine_dense(ref, query, T0, config)
    return time.perf_counter() - t0, time.process_time() - c0


def time_pairs(pairs, direct_cfg, dense_cfg, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    """``([n, 2], [n, 2])``: per pair the (wall, CPU) seconds of direct and of dense, each
    the minimum over ``repeat`` alternating runs."""
    ref, query, T0 = pairs[0]
    _direct(ref, query, T0, direct_cfg), _dense(ref, query, T0, dense_cfg)  # warm-up
    a, b = [], []
    for ref, query, T0 in pairs:
        ta, tb = [], []
        for _ in range(repeat):
            ta.append(_direct(ref, query, T0, direct_cfg))
            tb.append(_dense(ref, query, T0, dense_cfg))
        a.append(np.min(ta, 0))
        b.append(np.min(tb, 0))
    return np.array(a), np.array(b)


def _line(a: np.ndarray, b: np.ndarray) -> str:
    med = lambda x: float(np.median(x))  # noqa: E731
    return (f"direct {med(a[:, 0]):.3f} s wall / {med(a[:, 1]):.3f} s CPU, dense {med(b[:, 0]):.3f} s wall / "
            f"{med(b[:, 1]):.3f} s CPU a pair (medians; direct / dense wall {med(a[:, 0] / b[:, 0]):.2f})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("pnp_run", type=Path, help="an eval run's folder (results.json with the PnP poses)")
    ap.add_argument("--max-pairs", type=int, default=24)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--option", action="append", default=[], help="a direct option KEY=VALUE")
    args = ap.parse_args(argv)

    import torch

    from nerfels.data.readers import open_sequence
    from nerfels.methods.dense import DenseConfig
    from nerfels.methods.direct import split_options

    torch.set_num_threads(1)
    direct_cfg, _, _ = split_options(dict(o.split("=", 1) for o in args.option))
    res = json.loads((args.pnp_run / "results.json").read_text())
    seq = open_sequence(args.dataset)
    ok = [p for p in res["pairs"] if p["status"] == "ok"][: args.max_pairs]
    pairs = [(seq.find_frame(p["ref"]), seq.find_frame(p["query"]), np.asarray(p["T_query_ref"])) for p in ok]
    a, b = time_pairs(pairs, direct_cfg, DenseConfig(), args.repeat)
    w, h = pairs[0][0].width, pairs[0][0].height
    print(f"{args.dataset.name}, {len(pairs)} pairs at {w} x {h}: {_line(a, b)}")
    if args.synthetic:
        from nerfels.data.frame import Frame
        from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory
        from nerfels.geometry.numpy_ops import relative_pose
        from nerfels.solve.joint import perturb_pose

        config = SynthConfig(frames=60, width=320, height=240)
        scene = build_room(config)
        poses, _ = room_trajectory(scene, config)
        fr = [Frame(f"f{i}", *render_frame(scene, config.K, poses[i], 320, 240)[:2], config.K.copy(), poses[i])
              for i in (0, 1)]
        T0 = perturb_pose(relative_pose(poses[0], poses[1]), 0.03, 1.5, 0)
        a, b = time_pairs([(fr[0], fr[1], T0)] * 5, direct_cfg, DenseConfig(depth_max=6.0), args.repeat)
        print(f"synthetic room, 320 x 240: {_line(a, b)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
