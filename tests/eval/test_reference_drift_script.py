"""scripts/reference_drift.py: medians against the truth and the reference, on known poses."""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
import reference_drift  # noqa: E402

from nerfels.eval.gt_check import se3_exp_np  # noqa: E402


def _write(path, recs):
    path.write_text(json.dumps({"pairs": recs}))
    return str(path)


def test_distances_to_the_truth_and_the_reference(tmp_path):
    keys = [("a", "b"), ("b", "c"), ("c", "d")]
    T_gt = [se3_exp_np(np.r_[0.01 * k, 0, 0, 0.1, 0, 0]) for k in range(3)]
    T_ref = [se3_exp_np(np.r_[0, np.radians(0.2), 0, 0, 0, 0.01]) @ T for T in T_gt]  # 0.2 deg, 1 cm off
    ref = _write(tmp_path / "ref.json", [{"ref": a, "query": b, "status": "ok", "T_query_ref": Tr.tolist(),
                                          "T_gt": Tg.tolist()} for (a, b), Tr, Tg in zip(keys, T_ref, T_gt)]
                 + [{"ref": "x", "query": "y", "status": "fallback", "T_query_ref": np.eye(4).tolist(),
                     "T_gt": np.eye(4).tolist()}])
    at_ref = _write(tmp_path / "r.json", [{"ref": a, "query": b, "status": "ok", "T_query_ref": T.tolist()}
                                          for (a, b), T in zip(keys, T_ref)])
    T_p = [se3_exp_np(np.r_[np.radians(0.1), 0, 0, 0, 0, 0]) @ T for T in T_gt]  # 0.1 deg about x
    at_gt = _write(tmp_path / "g.json", [{"ref": a, "query": b, "status": "ok", "T_query_ref": T.tolist()}
                                         for (a, b), T in zip(keys, T_p)])
    out = tmp_path / "out.json"
    assert reference_drift.main([ref, "--run", f"pnp={at_gt}", "--run", f"m={at_ref}", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["n_pairs"] == 3  # the fallback pair is left out
    assert abs(d["reference_vs_gt"]["r_deg"] - 0.2) < 1e-9
    m, p = d["runs"]["m"], d["runs"]["pnp"]
    assert m["ref_r_deg"] < 1e-9 and abs(m["gt_r_deg"] - 0.2) < 1e-9 and m["nearer_ref_r"] == 3
    assert abs(p["gt_r_deg"] - 0.1) < 1e-9 and abs(p["ref_r_deg"] - np.hypot(0.1, 0.2)) < 1e-4 and p["nearer_ref_r"] == 0
    assert d["goal"]["m"]["ratio_r"] < 1e-6 and d["goal"]["m"]["met_r"]
