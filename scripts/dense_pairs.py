"""A dense pairs file for the per-frame test of docs/results.md §3.38: N frames of a sequence
(every STRIDE-th, from the first), each paired with the next NEIGHBOURS of them, kept where
their symmetric depth overlap (nerfels.data.pairs.overlap, as ``nerfels pairs`` computes it)
is at least MIN_OVERLAP.

    python scripts/dense_pairs.py DATASET OUT.csv --frames 40 [--stride 1] [--neighbours 6] [--min-overlap 0.4]
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("out")
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--neighbours", type=int, default=6)
    p.add_argument("--min-overlap", type=float, default=0.4)
    a = p.parse_args(argv)
    from nerfels.data.pairs import PairRecord, frame_view, overlap, relative_motion, write_pairs_csv
    from nerfels.data.readers import open_sequence

    seq = open_sequence(a.dataset)
    idx = [k * a.stride for k in range(a.frames) if k * a.stride < len(seq)]
    views = [frame_view(seq[i]) for i in idx]
    out = []
    for i in range(len(idx)):
        for j in range(i + 1, min(len(idx), i + 1 + a.neighbours)):
            ov = overlap(views[i], views[j])
            if ov < a.min_overlap:
                continue
            r, t = relative_motion(seq[idx[i]].T_world_cam, seq[idx[j]].T_world_cam)
            out.append(PairRecord(seq.names[idx[i]], seq.names[idx[j]], float(min(ov, 1.0)), float(r), float(t)))
    write_pairs_csv(a.out, out)
    print(f"{len(out)} pairs over {len(idx)} frames -> {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
