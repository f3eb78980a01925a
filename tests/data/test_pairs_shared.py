"""`nerfels pairs` and the overlap on the real HoloLens sequence (skips without ../shared/data)."""

from __future__ import annotations

from nerfels.cli import main
from nerfels.data import open_sequence
from nerfels.data.pairs import OverlapConfig, overlap, read_pairs_csv


def test_nerfels_pairs_on_hololens(shared_data, tmp_path, capsys):
    root = shared_data / "hololens-000"
    out = tmp_path / "pairs.csv"
    assert main(["pairs", str(root), "--stride", "2", "--out", str(out)]) == 0
    pairs = read_pairs_csv(out)
    names = {p.stem for p in (root / "images").glob("*.png")}
    # 94 frames scanned; the data README promises over 200 pairs at 40-80 % among all 187.
    assert len(pairs) >= 100, f"only {len(pairs)} pairs found"
    assert all(0.4 <= p.overlap <= 0.8 for p in pairs)
    assert all(p.ref in names and p.query in names and p.ref < p.query for p in pairs)
    assert all(0.0 <= p.rot_deg <= 180.0 and p.trans_m > 0.0 for p in pairs)
    assert "94 frames scanned" in capsys.readouterr().out


def test_real_frames_overlap_as_expected(shared_data):
    seq = open_sequence(shared_data / "hololens-000")
    cfg = OverlapConfig()
    assert overlap(seq[0], seq[0], cfg) == 1.0
    a, b = seq[10], seq[11]  # neighbours (two original frames, 5 deg / 0.22 m apart)
    plain = overlap(a, b, OverlapConfig(depth_check=False))
    assert plain > 0.7
    # Where the query measured depth, the neighbours' depths agree: the check then only
    # drops points landing on pixels without depth (about a fifth of HoloLens pixels).
    assert overlap(a, b, OverlapConfig(missing_depth_counts=True)) >= plain - 0.02
    assert 0.5 < overlap(a, b, cfg) <= plain
    assert overlap(seq[0], seq[150], cfg) < 0.05  # metres apart along a 30 m walk
