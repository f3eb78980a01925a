"""Reports: Markdown tables, cumulative-curve PNGs, and comparing runs."""

from __future__ import annotations

import json
import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from nerfels.cli import main as cli_main
from nerfels.errors import DatasetError
from nerfels.eval.metrics import summarize
from nerfels.eval.report import (
    compare_runs,
    errors_of,
    format_table,
    load_results,
    plot_curves,
    run_label,
    write_json_atomic,
    write_table,
)


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def fake_run(method: str, features: str, errors: list[tuple[float | None, float | None]], noise: float = 0.0) -> dict:
    """A results dict as ``run_evaluation`` writes it, for the given (t, R) errors."""
    pairs = [
        {
            "ref": f"frame-{i:06d}",
            "query": f"frame-{i + 1:06d}",
            "status": "ok" if t is not None else "failed",
            "t_err_m": t,
            "r_err_deg": r,
            "n_matches": 10,
            "n_inliers": 8,
            "seconds": {"total": 0.1},
        }
        for i, (t, r) in enumerate(errors)
    ]
    res = {
        "dataset": "/data/seq",
        "method": method,
        "features": features,
        "config": {"method": method, "features": features, "keypoint_noise_px": noise},
        "pairs": pairs,
    }
    res["summary"] = summarize(*errors_of(res))
    return res


def test_errors_of_marks_failures_infinite():
    res = fake_run("pnp", "sift", [(0.1, 2.0), (None, None), (0.3, 4.0)])
    t, r = errors_of(res)
    np.testing.assert_array_equal(t, [0.1, math.inf, 0.3])
    np.testing.assert_array_equal(r, [2.0, math.inf, 4.0])
    t, _ = errors_of(res, {("frame-000002", "frame-000003")})
    np.testing.assert_array_equal(t, [0.3])


def test_format_table_shows_the_numbers():
    res = fake_run("pnp", "sift", [(0.1, 2.0), (0.3, 4.0), (None, None), (0.7, 8.0)])
    text = format_table([("pnp / sift", res)])
    lines = text.splitlines()
    row1 = next(line for line in lines if line.startswith("| pnp / sift | pnp |"))
    # Cut-offs: @0.25 one pair (0.1, 2); @0.5 two (0.2, 3); @1 three (0.3667, 4.6667).
    assert row1 == (
        "| pnp / sift | pnp | sift | 4 | 1 | 0.1000 | 2.0000 | 1 | 0.2000 | 3.0000 | 2 | 0.3667 | 4.6667 | 3 |"
    )
    row2 = [line for line in lines if line.startswith("| pnp / sift |")][1]
    # Medians over 0.1 0.3 0.7 inf -> 0.5 and 6; no pair is under 5 cm; AUC@5 = .25*... by metrics.
    auc = res["summary"]["auc_r_deg"]
    assert row2 == (
        f"| pnp / sift | 0.5000 | 6.000 | 0.0 | 0.0 | {100 * auc['5']:.1f} | {100 * auc['10']:.1f} | {100 * auc['20']:.1f} |"
    )
    # Header and separator have as many cells as the rows.
    for head, row in ((lines[3], row1), (lines[11], row2)):
        assert head.count("|") == row.count("|")


def test_table_prints_dashes_for_missing_values(tmp_path):
    res = fake_run("pnp", "disk", [(None, None), (None, None)])
    write_table([("x", res)], tmp_path / "t.md", title="all failed")
    text = (tmp_path / "t.md").read_text()
    assert text.startswith("# all failed\n")
    assert "| x | pnp | disk | 2 | 2 | – | – | 0 |" in text
    assert "| x | – | – | 0.0 | 0.0 | 0.0 | 0.0 | 0.0 |" in text


def test_plot_curves_writes_png_of_requested_size(tmp_path):
    runs = [
        ("a", [0.1, 0.2, None, 0.5], [1.0, 3.0, None, 9.0]),
        ("b", [0.05, 0.4, 2.0, 0.3], [0.5, 2.0, 30.0, 4.0]),
        ("all failed", [None], [None]),
        ("empty", [], []),
    ]
    plot_curves(runs, tmp_path / "c.png")
    assert png_size(tmp_path / "c.png") == (1200, 480)
    plot_curves(runs[:1], tmp_path / "d.png", size_px=(640, 320), dpi=80)
    assert png_size(tmp_path / "d.png") == (640, 320)
    import matplotlib

    # The plot went through a private Agg canvas: no pyplot figure left open.
    assert "matplotlib.pyplot" not in __import__("sys").modules or not matplotlib.pyplot.get_fignums()


def test_run_label():
    assert run_label(fake_run("pnp", "gt", [])) == "pnp / gt"
    assert run_label(fake_run("pnp", "gt", [], noise=1.5)) == "pnp / gt (noise 1.5 px)"


def _write_run(folder: Path, res: dict) -> Path:
    folder.mkdir(parents=True)
    write_json_atomic(folder / "results.json", res)
    return folder


def test_compare_runs_same_pairs(tmp_path):
    a = _write_run(tmp_path / "a", fake_run("pnp", "sift", [(0.1, 2.0), (0.3, 4.0), (None, None)]))
    b = _write_run(tmp_path / "b", fake_run("pnp", "sift", [(0.05, 1.0), (0.2, 3.0), (0.6, 6.0)]))
    c = _write_run(tmp_path / "c", fake_run("nerfels", "sift", [(0.04, 0.5), (0.1, 1.0), (0.2, 2.0)]))
    out = tmp_path / "cmp"
    cmp = compare_runs([a, b, c], out)
    assert cmp["same_pairs"] is True and cmp["n_common_pairs"] == 3
    # Two runs share "pnp / sift": the folder name tells them apart.
    assert [r["label"] for r in cmp["runs"]] == ["pnp / sift [a]", "pnp / sift [b]", "nerfels / sift"]
    assert cmp["runs"][2]["summary"]["cutoffs"]["0.25"] == {
        "n": 3, "mean_t_err_m": pytest.approx(0.34 / 3), "mean_r_err_deg": pytest.approx(3.5 / 3)
    }
    on_disk = json.loads((out / "compare.json").read_text())
    assert on_disk["runs"][0]["summary"]["n_failed"] == 1
    table = (out / "table.md").read_text()
    assert table.count("| pnp / sift [a] |") == 2 and "common to all runs" not in table
    assert png_size(out / "curves.png") == (1200, 480)


def test_compare_runs_different_pairs_adds_common_section(tmp_path):
    a = _write_run(tmp_path / "a", fake_run("pnp", "sift", [(0.1, 2.0), (0.3, 4.0), (0.5, 5.0)]))
    b = _write_run(tmp_path / "b", fake_run("pnp", "disk", [(0.2, 1.0)]))
    cmp = compare_runs([a, b], tmp_path / "cmp")
    assert cmp["same_pairs"] is False and cmp["n_common_pairs"] == 1
    assert cmp["runs"][0]["summary"]["n_pairs"] == 3
    assert cmp["runs"][0]["summary_common"]["n_pairs"] == 1
    assert cmp["runs"][0]["summary_common"]["median_t_err_m"] == pytest.approx(0.1)
    assert "## Over the 1 pairs common to all runs" in (tmp_path / "cmp" / "table.md").read_text()


def test_compare_of_runs_sharing_no_pair_says_so_and_prints_no_empty_tables(tmp_path, capsys):
    """Session 15's probe: two runs of one dataset on disjoint pairs gave a "common to all runs"
    section of tables full of dashes and an empty per-pair table, exit 0 and no word; now one
    sentence in table.md and a note on stderr."""
    from nerfels.cli import main

    a = _write_run(tmp_path / "a", fake_run("pnp", "sift", [(0.1, 2.0)]))
    shifted = fake_run("planar", "sift", [(0.2, 1.0), (0.3, 1.5)])
    for p in shifted["pairs"]:  # frames 5 -> 6 and 6 -> 7: none of a's
        p["ref"], p["query"] = (f"frame-{int(p[k][-6:]) + 5:06d}" for k in ("ref", "query"))
    b = _write_run(tmp_path / "b", shifted)
    assert main(["compare", str(a), str(b), "--out", str(tmp_path / "cmp")]) == 0
    err = capsys.readouterr().err.strip()
    assert err == "nerfels compare: note: the runs share no pair; their tables are not comparable"
    doc = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert doc["n_common_pairs"] == 0 and doc["pairs_against_pnp"] == []
    table = (tmp_path / "cmp" / "table.md").read_text()
    assert ("## No pair common to all runs\n\nThe runs evaluated different pairs (1, 2) and share none: "
            "each table above is over its run's own pairs") in table
    assert "common to all runs\n\nThe runs evaluated" in table and "Over the 0 pairs" not in table
    assert "Per pair against" not in table and table.count("| pnp / sift |") == 2  # its two own tables
    # one pair in common: the common section and the per-pair table as before, no note
    c = _write_run(tmp_path / "c", fake_run("planar", "sift", [(0.2, 1.0), (0.3, 1.5)]))
    assert main(["compare", str(a), str(c), "--out", str(tmp_path / "cmp2")]) == 0
    assert capsys.readouterr().err == ""
    table = (tmp_path / "cmp2" / "table.md").read_text()
    assert "## Over the 1 pairs common to all runs" in table and "## Per pair against pnp / sift" in table


def test_load_results_errors_name_the_file(tmp_path):
    with pytest.raises(DatasetError, match="no results file"):
        load_results(tmp_path)
    (tmp_path / "results.json").write_text("[1, 2")
    with pytest.raises(DatasetError, match=r"results.json: not valid JSON"):
        load_results(tmp_path)
    (tmp_path / "results.json").write_text('{"method": "pnp"}')
    with pytest.raises(DatasetError, match="missing keys"):
        load_results(tmp_path / "results.json")
    (tmp_path / "results.json").write_text(
        json.dumps({"method": "pnp", "features": "sift", "config": {}, "pairs": [{"ref": "a"}]})
    )
    with pytest.raises(DatasetError, match=r"pairs\[0\] lacks"):
        load_results(tmp_path)


@pytest.mark.parametrize("text, shown", [("NaN", "nan"), ("Infinity", "inf"), ("-Infinity", "-inf"), ("-0.5", "-0.5"),
                                         ('"0.1"', "'0.1'"), ("true", "True"), ("[0.1]", "[0.1]")])
def test_an_error_that_is_no_error_names_the_file_pair_and_field_in_one_line(tmp_path, capsys, text, shown):
    """``"t_err_m": NaN`` (Python's json reads it) made ``nerfels compare`` end in a
    traceback from ``as_errors`` ("ValueError: t_err_m: NaN error at positions [0]"), and
    ``eval`` resuming the run read it too (session 17).  Null stays a missing error."""
    good = fake_run("pnp", "sift", [(0.1, 2.0), (0.2, 3.0)])
    text_run = json.dumps(good).replace('"t_err_m": 0.2', f'"t_err_m": {text}')
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "results.json").write_text(text_run)
    message = (rf"^{bad / 'results.json'}: pairs\[1\] \(frame-000001 -> frame-000002\): t_err_m must be null or a "
               rf"finite number >= 0, found {re.escape(shown)} \(edited by hand, or not written by `nerfels eval`, "
               r"which writes strict JSON\)$")
    with pytest.raises(DatasetError, match=message):
        load_results(bad)
    other = _write_run(tmp_path / "good", good)
    assert cli_main(["compare", str(bad), str(other), "--out", str(tmp_path / "cmp")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "t_err_m must be null" in err
    assert not (tmp_path / "cmp").exists()
    null = json.loads(json.dumps(good))
    null["pairs"][1].update(status="failed", t_err_m=None, r_err_deg=None)
    (bad / "results.json").write_text(json.dumps(null))
    assert math.isinf(errors_of(load_results(bad))[0][1])


def test_cli_compare(tmp_path, capsys):
    a = _write_run(tmp_path / "a", fake_run("pnp", "sift", [(0.1, 2.0)]))
    b = _write_run(tmp_path / "b", fake_run("pnp", "gt", [(0.01, 0.2)]))
    assert cli_main(["compare", str(a), str(b), "--out", str(tmp_path / "cmp")]) == 0
    assert "| pnp / gt | pnp | gt |" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "cmp").iterdir()) == ["compare.json", "curves.png", "table.md"]
    assert cli_main(["compare", str(tmp_path / "missing"), "--out", str(tmp_path / "cmp2")]) == 1
    assert "no results file" in capsys.readouterr().err


def test_compare_never_pairs_up_frames_of_different_datasets(tmp_path):
    """Two sequences with the same frame names: the pairs are not common, whatever their names."""
    pairs = [(0.1, 2.0), (0.3, 4.0)]
    a = _write_run(tmp_path / "a", {**fake_run("pnp", "sift", pairs), "dataset": str(tmp_path / "seq-a")})
    b = _write_run(tmp_path / "b", {**fake_run("nerfels", "sift", pairs), "dataset": str(tmp_path / "seq-b")})
    c = _write_run(tmp_path / "c", {**fake_run("planar", "sift", pairs), "dataset": str(tmp_path / "x" / ".." / "seq-a")})
    cmp = compare_runs([a, b], tmp_path / "cmp")
    assert cmp["same_pairs"] is False and cmp["n_common_pairs"] == 0
    assert "on 2 different datasets" in (tmp_path / "cmp" / "table.md").read_text()
    same = compare_runs([a, c], tmp_path / "cmp2")  # one dataset spelt two ways
    assert same["same_pairs"] is True and same["n_common_pairs"] == 2
