"""``scripts/regrid17_table.py``: the distances and medians of docs/results.md §3.74's tables on
hand-built runs (closed forms: a rotation about y and camera centres whose gap the translation
part alone would not give), and the ratio row from a compare document."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]


def _table():
    spec = importlib.util.spec_from_file_location("regrid17_table", ROOT / "scripts" / "regrid17_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pose(deg: float, centre) -> np.ndarray:  # [4, 4] T_query_ref with camera centre `centre`
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("y", deg, degrees=True).as_matrix()
    T[:3, 3] = -T[:3, :3] @ np.asarray(centre, np.float64)
    return T


def _run(path: Path, poses: dict, errs: dict, regrid: dict | None = None, cpu: float | None = None) -> str:
    pairs = []
    for (ref, query), T in poses.items():
        p = {"ref": ref, "query": query, "status": "ok", "T_query_ref": T.tolist(),
             "r_err_deg": errs[ref, query][0], "t_err_m": errs[ref, query][1], "extras": {}}
        if regrid is not None:
            p["extras"]["regrid"] = regrid[ref, query]
        pairs.append(p)
    pairs.append({"ref": "x", "query": "y", "status": "failed"})  # a failed pair is left out
    path.mkdir(parents=True)
    (path / "results.json").write_text(json.dumps({"pairs": pairs, "complete": True}))
    if cpu is not None:
        Path(str(path) + ".time").write_text(f"\tUser time (seconds): {cpu - 1}\n\tSystem time (seconds): 1.0\n")
    return str(path)


def test_distance_is_the_rotation_angle_and_the_centre_gap():
    t = _table()
    A, B = _pose(1.5, [1.0, 0.0, 2.0]), _pose(0.0, [1.03, 0.0, 2.04])
    r, c = t.distance(A, B)
    assert r == pytest.approx(1.5, abs=1e-9) and c == pytest.approx(5.0, abs=1e-9)
    # the translation parts alone are 5 cm apart in neither direction
    assert abs(100 * np.linalg.norm(A[:3, 3] - B[:3, 3]) - 5.0) > 1.0


def test_ends_row_medians(tmp_path):
    t = _table()
    keys = [("a", "b"), ("b", "c"), ("c", "d")]
    gt0 = {k: _pose(0.0, [0, 0, 0]) for k in keys}
    pnp0 = {k: _pose(d, [0, 0, 0.01 * i]) for i, (k, d) in enumerate(zip(keys, (0.1, 0.3, 0.2)))}
    gtk = {k: _pose(0.0, [0, 0, 0]) for k in keys}
    pnpk = {k: _pose(d, [0, 0, 0]) for k, d in zip(keys, (0.01, 0.05, 0.02))}
    errs = {k: (0.1 * (i + 1), 0.01 * (i + 1)) for i, k in enumerate(keys)}
    rg = {k: {"n_rounds": n, "stop": s} for k, n, s in zip(keys, (1, 2, 5), ("converged", "converged", "rounds"))}
    runs = [_run(tmp_path / "gt0", gt0, errs), _run(tmp_path / "pnp0", pnp0, errs),
            _run(tmp_path / "gtk", gtk, errs, rg, cpu=12.0), _run(tmp_path / "pnpk", pnpk, errs, rg)]
    row = t.ends_row("x", *runs)
    assert row["pairs"] == 3
    assert row["apart0"] == pytest.approx((0.2, 1.0)) and row["apartk"] == pytest.approx((0.02, 0.0), abs=1e-9)
    assert row["err"][0] == pytest.approx((0.2, 2.0))
    assert row["rounds"] == 2 and row["max_rounds"] == 5 and row["stops"] == {"converged": 4, "rounds": 2}
    assert row["cpu"] == [pytest.approx(12.0), None]
    Path(runs[2] + ".time.stage2").write_text("\tUser time (seconds): 3.0\n")  # evp's later stage adds
    assert t.cpu_seconds(runs[2]) == pytest.approx(15.0)
    assert row["moved_pnp"] == pytest.approx((0.2 - 0.02, 1.0), abs=1e-9)  # medians of 0.09 / 0.28 / 0.18, 0 / 1 / 2 cm
    assert "**0.020 / 0.00**" in t.fmt_ends([row])


def test_ratio_row(tmp_path):
    t = _table()

    def doc(ratio_r, ratio_t):
        axis = lambda ratio, med: {"ratio": ratio, "ratio_ci": [ratio - 0.1, ratio + 0.1], "nearer": 7,
                                   "farther": 4, "sign_p": 0.55, "median_other": med}
        return {"paired": {"runs": [{"n_pairs": 11, "r": axis(ratio_r, 0.25), "t": axis(ratio_t, 0.012)}]}}

    for name, d in (("p", doc(0.9, 1.1)), ("b", doc(1.0, 0.95))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "compare.json").write_text(json.dumps(d))
    row = t.ratio_row("x", str(tmp_path / "p"), str(tmp_path / "b"))
    assert row.startswith("| x | 11 | 0.250 / 1.20 | 0.90 (0.80–1.00) / 1.10 (1.00–1.20) |")
    assert "1.00 (0.90–1.10) / 0.95 (0.85–1.05)" in row and "7/4 (p 0.55)" in row
