"""A match cache for one sequence that holds another sequence's matches (docs/results.md §3.61).

The antialiased room (``nerfels synth --supersample 4``) has the point-sampled room's
geometry, poses and depth exactly, but its own colour, so SIFT finds other keypoints on it
and the photometric methods place their patches elsewhere. To compare the two rooms' images
alone, this writes, for every pair of PAIRS, the matches the point-sampled room's cache
(``--from-cache``, on ``--from``) holds into a new cache (``--out``) under the key the
antialiased room's frames give (``nerfels.methods.memo.match_key``): an eval on the
antialiased room with ``--match-cache OUT`` then solves with the point-sampled room's
keypoints, and its PnP is the point-sampled room's PnP (same matches, same depth).

    python scripts/antialias_swap.py --from /work/runs9/demo-room --from-cache /work/cache/demo-room-sift \\
        --to runs/room-aa PAIRS.csv --out runs/aa/sift-ptm
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    from nerfels.data.pairs import pair_seed
    from nerfels.methods import MethodContext
    from nerfels.methods.memo import PnPMemo
    from nerfels.pipeline import MethodSpec, build_method, open_pair
    from render_fidelity import read_pairs

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pairs")
    ap.add_argument("--from", dest="src", required=True, help="the sequence whose matches are taken")
    ap.add_argument("--from-cache", required=True, help="its match cache (read only)")
    ap.add_argument("--to", required=True, help="the sequence the new cache answers for")
    ap.add_argument("--out", required=True, help="the new match cache")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    for ref, query in read_pairs(a.pairs):
        src, dst = open_pair(a.src, ref, query), open_pair(a.to, ref, query)
        if not (np.array_equal(src.ref.depth, dst.ref.depth) and np.array_equal(src.query.depth, dst.query.depth)
                and np.array_equal(src.T_query_ref_gt, dst.T_query_ref_gt)):
            raise SystemExit(f"{ref} -> {query}: the two sequences' depth or poses differ; their matches do not carry over")
        seed = pair_seed(a.seed, ref, query)
        memo_src = PnPMemo(size=0, root=a.from_cache)
        build_method(MethodSpec("pnp", MethodContext(features=a.features, seed=a.seed, pnp_memo=memo_src)), memo=memo_src)
        rng = np.random.default_rng(seed)
        matches = memo_src.pipeline.match_pair(src.ref, src.query, rng)
        hit, after = memo_src.last_hit, rng.bit_generator.state
        memo_dst = PnPMemo(size=0, root=a.out)
        build_method(MethodSpec("pnp", MethodContext(features=a.features, seed=a.seed, pnp_memo=memo_dst)), memo=memo_dst)
        inner = memo_dst.pipeline.pipeline

        def given(ref_frame, query_frame, g, _m=matches, _after=after):  # the source's matches, its rng end state
            g.bit_generator.state = _after
            return _m

        inner.match_pair = given  # this instance only: the key still comes from its config and dst's frames
        got = memo_dst.pipeline.match_pair(dst.ref, dst.query, np.random.default_rng(seed))
        assert got is matches and memo_dst.match_misses == 1
        print(f"{ref} -> {query}: {len(matches)} matches "
              f"({'cache hit' if hit else 'computed'} on {a.src}) stored for {a.to}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
