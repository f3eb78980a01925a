"""results.json stays bit-identical across refactors (issue #14): a small eval of ``pnp``
and ``planar`` (20 Adam steps) on a tiny synthetic sequence with ``gt`` matches and 1 px
of keypoint noise, directly and through a match cache, compared with the poses and
inlier counts recorded before the refactor (``fixtures/golden_results.json``).

The fixture was written by ``python tests/eval/test_golden_results.py --write`` at
commit 467e9f8; rewrite it only for a change that is meant to move results, and say so
in the commit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.eval.harness import run_evaluation
from nerfels.methods import MethodContext

FIXTURE = Path(__file__).parent / "fixtures" / "golden_results.json"
N_FRAMES = 4
# (run name, method, options, through a match cache).  accept_max_ambiguity=1.0: the
# confidence test's ambiguity threshold before its default became 0.87 (docs/results.md
# §7.5): at 64 x 48 the first pair's 13 matches with 1 px noise leave the rotation
# undetermined (predicted std 4.8 deg, a pose 12.7 deg away explains them 89% as well), so
# 0.87 rightly fails it; these runs guard the poses across refactors, not that test.
KEEP = {"accept_max_ambiguity": 1.0}
RUNS = (
    ("pnp", "pnp", dict(KEEP), False),
    ("planar", "planar", {"preset": "paper", "iters": 20, **KEEP}, False),  # the Adam default when recorded
    ("pnp-cached", "pnp", dict(KEEP), True),
    ("planar-cached", "planar", {"preset": "paper", "iters": 20, **KEEP}, True),
)


def _scene(root: Path) -> tuple[Path, Path]:
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=N_FRAMES, width=64, height=48), progress=False)
    names = [f"frame-{i:06d}" for i in range(N_FRAMES)]
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(names[i], names[i + 1], 0.5, 10.0, 0.3) for i in range(N_FRAMES - 1)])
    return seq, pairs


def _poses(root: Path) -> dict[str, list[dict]]:
    """Per run, per pair: the names, status, estimated and initial poses, match counts."""
    seq, pairs = _scene(root)
    out = {}
    for name, method, options, cached in RUNS:
        ctx = MethodContext(features="gt", keypoint_noise_px=1.0, seed=3, options=dict(options))
        cache = root / "cache" if cached else None
        res = run_evaluation(seq, pairs, method, ctx, root / name, progress=False, match_cache=cache)
        out[name] = [{k: rec.get(k) for k in ("ref", "query", "status", "T_query_ref", "T_query_ref_init",
                                              "n_matches", "n_inliers")} for rec in res["pairs"]]
    return out


def test_results_are_bit_identical_to_the_recorded_ones(tmp_path):
    expected = json.loads(FIXTURE.read_text())
    got = json.loads(json.dumps(_poses(tmp_path)))  # the same float -> JSON path as the fixture
    assert sorted(got) == sorted(expected)
    for name in expected:
        assert len(got[name]) == len(expected[name]) == N_FRAMES - 1
        for g, e in zip(got[name], expected[name]):
            assert g["status"] == e["status"] == "ok", (name, g)
            assert g == e, (name, g["ref"], g["query"])  # exact: every float bit for bit


if __name__ == "__main__" and "--write" in sys.argv:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        FIXTURE.write_text(json.dumps(_poses(Path(d)), indent=1) + "\n")
    print(f"wrote {FIXTURE}")
