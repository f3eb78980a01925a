"""``scripts/mview20_leak.py`` and ``scripts/mview20_views.py`` (docs/results.md §3.83): which
selected training Nerfels had a crop in the query frame, counted against a hand-made mined set
(training crops, held-out-only crops, crops in other frames, a query outside the mined frames),
and the views per Nerfel with the query's use flagged."""

import json

import numpy as np

from tests.helpers import load_script


def _mined(path):
    """Frames a, b, c; Nerfel 0 seen in b (training), Nerfel 1 in b (held out only), Nerfel 2
    in b (held out) and b (training), Nerfel 3 only in a and c."""
    np.savez(path, frame_names=np.array(["a", "b", "c"]), frame_index=np.array([1, 1, 1, 1, 0, 2]),
             nerfel_index=np.array([0, 1, 2, 2, 3, 3]), is_val=np.array([False, True, True, False, False, False]))


def test_leaks_counts_the_selected_nerfels_trained_on_the_query(tmp_path):
    _mined(tmp_path / "m.npz")
    run = {"pairs": [
        {"ref": "a", "query": "b", "status": "ok", "r_err_deg": 0.1, "t_err_m": 0.01,
         "extras": {"nerfel_index": [0, 1, 2, 3]}},
        {"ref": "a", "query": "c", "status": "ok", "r_err_deg": 0.2, "t_err_m": 0.02,
         "extras": {"nerfel_index": [0, 1]}},
        {"ref": "a", "query": "z", "status": "ok", "r_err_deg": 0.3, "t_err_m": 0.03, "extras": {"nerfel_index": [3]}}]}
    (tmp_path / "r.json").write_text(json.dumps(run))
    rows = load_script("mview20_leak").leaks(str(tmp_path / "m.npz"), str(tmp_path / "r.json"))
    # query b: 0 and 2 trained on it, 1 held out only, 3 never there; query c: none of 0, 1; z: not mined
    assert [(r["n"], r["train"], r["val"], r["query_mined"]) for r in rows] == [(4, 2, 1, True), (2, 0, 0, True),
                                                                                (1, 0, 0, False)]


def test_views_counts_and_flags_the_query(tmp_path, capsys):
    run = {"pairs": [{"ref": "a", "query": "q", "extras": {"inversion_views": [["a"], ["a", "b", "c"]]}},
                     {"ref": "a", "query": "q", "extras": {"inversion_views": [["a"], ["a"]]}},
                     {"ref": "a", "query": "q", "extras": {"inversion_views": [["a", "q"]]}}]}
    (tmp_path / "r.json").write_text(json.dumps(run))
    import sys

    mod = load_script("mview20_views")
    old = sys.argv
    sys.argv = ["mview20_views", str(tmp_path / "r.json")]
    try:
        mod.main()
    finally:
        sys.argv = old
    out = capsys.readouterr().out
    assert "5 Nerfels over 3 pairs; by views 1: 3, 2: 1, 3: 1" in out and "mean 1.60" in out
    assert "reference alone for every Nerfel: 1" in out and "Nerfels fitted to the query: 1" in out
