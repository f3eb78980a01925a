"""``nerfels compare``'s per-pair table against PnP and its curves zoomed to the data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfels.eval.report import compare_runs, format_pair_deltas, pair_deltas, zoomed_range
from tests.eval.test_report import _write_run, fake_run


def test_zoomed_range_ends_past_the_data():
    t = [np.array([0.01, 0.02, 0.03, np.inf]), np.array([0.005, 0.04])]
    end = zoomed_range(t, cap=1.0, floor=1e-3)
    assert end == pytest.approx(1.25 * np.percentile([0.01, 0.02, 0.03, 0.005, 0.04], 95))
    assert zoomed_range([np.array([5.0])], cap=1.0, floor=1e-3) == 1.0  # never past the cap
    assert zoomed_range([np.array([0.0])], cap=1.0, floor=1e-3) == 1e-3  # exact runs: the floor
    assert zoomed_range([np.array([np.inf])], cap=20.0, floor=0.01) == 20.0  # nothing finite: the cap


def test_the_per_pair_table_against_pnp(tmp_path):
    a = _write_run(tmp_path / "pnp", fake_run("pnp", "sift", [(0.04, 1.0), (0.02, 0.5), (None, None)]))
    b = _write_run(tmp_path / "nf", fake_run("nerfels", "sift", [(0.01, 0.4), (0.03, 0.25), (0.05, 0.9)]))
    cmp = compare_runs([a, b], tmp_path / "cmp")
    rows = cmp["pairs_against_pnp"]
    assert [r["pair"] for r in rows] == [f"frame-{i:06d} -> frame-{i + 1:06d}" for i in range(3)]
    nf = [r["runs"]["nerfels / sift"] for r in rows]
    assert nf[0]["dt_m"] == pytest.approx(-0.03) and nf[0]["dr_deg"] == pytest.approx(-0.6)
    assert nf[1]["dt_m"] == pytest.approx(0.01) and nf[1]["dr_deg"] == pytest.approx(-0.25)
    assert nf[2]["dt_m"] is None and nf[2]["t_err_m"] == 0.05  # PnP failed that pair
    table = (tmp_path / "cmp" / "table.md").read_text()
    assert "## Per pair against pnp / sift" in table
    assert "| frame-000000 -> frame-000001 | 4.00, 1.000 | -3.00, -0.600 |" in table
    assert "| frame-000002 -> frame-000003 | failed | 5.00, 0.900 (PnP failed) |" in table
    assert json.loads((tmp_path / "cmp" / "compare.json").read_text())["pairs_against_pnp"] == rows
    # without a pnp run: no such section
    c = compare_runs([b, _write_run(tmp_path / "nf2", fake_run("planar", "sift", [(0.01, 0.4)]))], tmp_path / "c2")
    assert "pairs_against_pnp" not in c
    assert format_pair_deltas([], "pnp") == "" and pair_deltas(["x"], [fake_run("pnp", "sift", [])], 0) == []



@pytest.mark.parametrize("leave_kib, fails", [(0, "table.md"), (24, "curves.png")])
def test_a_full_disk_leaves_the_earlier_outputs_whole(full_disk, tmp_path, leave_kib, fails):
    """``nerfels compare`` writes table.md, curves.png and compare.json in that order, each
    atomically: on a real full disk (a filled tmpfs; no room at all, or room for table.md's
    2 KB but not curves.png's 40 KB) the file that does not fit and the later ones stay byte
    for byte as the earlier run wrote them, with no temporary beside them."""
    import errno

    from tests.helpers import fill_disk

    a = _write_run(tmp_path / "pnp", fake_run("pnp", "sift", [(0.04, 1.0), (0.02, 0.5)]))
    b = _write_run(tmp_path / "nf", fake_run("nerfels", "sift", [(0.01, 0.4), (0.03, 0.25)]))
    c = _write_run(tmp_path / "pl", fake_run("planar", "sift", [(0.02, 0.3), (0.01, 0.2)]))
    out = full_disk / "cmp"
    names = ["table.md", "curves.png", "compare.json"]
    compare_runs([a, b], out)
    good = {n: (out / n).read_bytes() for n in names}
    fill_disk(full_disk, leave_kib * 1024)
    with pytest.raises(OSError) as info:
        compare_runs([a, b, c], out, overwrite=True)  # three runs: every file would differ
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(out / fails)
    for i, n in enumerate(names):
        assert ((out / n).read_bytes() == good[n]) == (i >= names.index(fails)), n
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    (full_disk / "filler").unlink()
    compare_runs([a, b, c], out, overwrite=True)  # with room again, all three anew
    assert all((out / n).read_bytes() != good[n] for n in names)
