"""Pairs covering every frame of a sequence, for §3.38's per-frame fit (docs/results.md §3.84):
each frame with the next ``--steps`` frames (default 1 2), overlap and motion computed as
``nerfels pairs`` writes them.

    python scripts/crops20_chain.py DATASET OUT.csv [--steps 1 2]
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("out")
    ap.add_argument("--steps", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args(argv)
    from nerfels.data.pairs import PairRecord, frame_view, overlap, relative_motion, write_pairs_csv
    from nerfels.data.readers import open_sequence

    seq = open_sequence(a.dataset)
    views = [frame_view(f) for f in seq]
    pairs = []
    for i in range(len(seq)):
        for s in a.steps:
            j = i + s
            if j < len(seq):
                r, t = relative_motion(seq.poses[i], seq.poses[j])
                pairs.append(PairRecord(ref=seq.names[i], query=seq.names[j], overlap=overlap(views[i], views[j]),
                                        rot_deg=r, trans_m=t))
    write_pairs_csv(a.out, pairs)
    print(f"{a.out}: {len(pairs)} pairs over {len(seq)} frames")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
