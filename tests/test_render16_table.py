"""scripts/render16_table.py: a run's row is read from each compare.json by its folder name,
with the ratio, its interval and the nearer count of each axis, and its CPU seconds."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("render16_table", ROOT / "scripts" / "render16_table.py")
rt = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rt)


def _axis(ratio, lo, hi, nearer, farther, p, med):
    return {"ratio": ratio, "ratio_ci": [lo, hi], "nearer": nearer, "farther": farther, "ties": 0, "sign_p": p,
            "median_other": med}


def _compare(tmp, name, rows):
    d = tmp / name
    d.mkdir()
    (d / "compare.json").write_text(json.dumps({"paired": {"runs": rows}}))
    return d


def test_rows_by_folder_name_and_cpu(tmp_path):
    a = _compare(tmp_path, "cmp-pnp", [
        {"label": "nerfels / sift [run-b]", "r": _axis(0.5, 0.4, 0.6, 3, 19, 0.001, 0.2),
         "t": _axis(2.0, 1.5, 2.5, 20, 2, 0.0001, 0.031)},
        {"label": "nerfels / sift [run-a]", "r": _axis(1.25, 1.0, 1.5, 8, 14, 0.29, 0.417),
         "t": _axis(1.62, 1.17, 2.61, 4, 18, 0.004, 0.0253)}])
    b = _compare(tmp_path, "cmp-n", [{"label": "nerfels / sift [run-b]", "r": _axis(0.9, 0.8, 1.0, 14, 8, 0.29, 0.2),
                                      "t": _axis(1.1, 1.0, 1.2, 10, 12, 0.83, 0.031)}])
    run_a, run_b = tmp_path / "runs" / "run-a", tmp_path / "runs" / "run-b"
    run_a.parent.mkdir()
    Path(str(run_a) + ".time").write_text("\tUser time (seconds): 150.5\n\tSystem time (seconds): 9.5\n")
    out = rt.table([str(run_a), str(run_b)], [("PnP", str(a)), ("N", str(b))], cpu=True).splitlines()
    assert out[2].startswith("| run-a | 0.417 / 2.53 | 1.25 (1.00–1.50); 8 of 22 (0.29) \\| 1.62 (1.17–2.61); 4 of 22")
    assert out[2].endswith("| – | 160 |")  # run-a is not in cmp-n; 150.5 + 9.5 CPU s
    assert "| run-b | 0.200 / 3.10 | 0.50 (0.40–0.60); 3 of 22 (0.001)" in out[3] and "0.90 (0.80–1.00); 14 of 22" in out[3]
    assert out[3].endswith("| – |")  # no .time file


def test_a_run_alone_of_its_method_is_found_by_its_plain_label(tmp_path):
    a = _compare(tmp_path, "cmp", [{"label": "simulated / sift", "r": _axis(0.76, 0.5, 1.1, 13, 9, 0.52, 0.247),
                                    "t": _axis(1.07, 0.6, 1.3, 9, 13, 0.52, 0.0166)}])
    run = tmp_path / "sim24"
    run.mkdir()
    (run / "results.json").write_text(json.dumps({"method": "simulated", "features": "sift"}))
    out = rt.table([str(run)], [("PnP", str(a))], cpu=False).splitlines()
    assert out[2].startswith("| sim24 | 0.247 / 1.66 | 0.76 (0.50–1.10); 13 of 22")
