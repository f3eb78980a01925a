"""scripts/bstK_table.py (docs/results.md §3.64): one row a run from `nerfels compare`'s compare.json,
on small files whose answers are known by hand."""

from __future__ import annotations

import json
import sys

import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def tab():
    return load_script("bstK_table")


def _side(median, ratio, ci, nearer, farther, p=0.5):
    return {"median_other": median, "ratio": ratio, "ratio_ci": ci, "nearer": nearer, "farther": farther,
            "sign_p": p}


def _compare(path, base_dir, rows):
    """rows: {run dir: (r side, t side, n_pairs)}; labels as `nerfels compare` writes them for >1 run."""
    runs = [{"dir": str(base_dir), "label": "pnp / sift"}]
    paired = []
    for i, (d, (r, t, n)) in enumerate(rows.items()):
        label = f"nerfels / sift [{d.name}]" if len(rows) > 1 else "nerfels / sift"
        runs.append({"dir": str(d), "label": label})
        paired.append({"label": label, "n_pairs": n, "r": r, "t": t})
    path.write_text(json.dumps({"runs": runs, "paired": {"runs": paired}}))
    return str(path)


def _run(path, converged, cpu=None):
    """A results.json with one ok pair per entry of converged ('' = ran every iteration) and a failed pair."""
    path.mkdir(parents=True)
    pairs = [{"status": "ok", "extras": {"refine": {"converged": c}}} for c in converged]
    pairs.append({"status": "failed", "extras": {}})
    (path / "results.json").write_text(json.dumps({"pairs": pairs}))
    if cpu is not None:
        (path.parent / f"{path.name}.time").write_text(f"\tUser time (seconds): {cpu[0]}\n"
                                                       f"\tSystem time (seconds): {cpu[1]}\n")
    return path


def test_verdict(tab):
    assert tab._verdict([0.5, 0.7], 0.75) == "below"  # the goal certainly met
    assert tab._verdict([0.7, 0.9], 0.75) == "inside"
    assert tab._verdict([0.8, 1.2], 0.75) == "above"  # certainly missed


def test_rows(tab, tmp_path, capsys, monkeypatch):
    pnp = tmp_path / "K-pnp"
    a = _run(tmp_path / "K-nrf24-bp-gt", ["", "step below lm_step_tol", ""], cpu=(7.5, 0.5))
    b = _run(tmp_path / "K-nrf24-b0-gt", ["", "", ""])
    cp = _compare(tmp_path / "pnp.json", pnp, {
        a: (_side(2.0, 0.99, [0.70, 1.22], 9, 10), _side(0.0458, 1.40, [1.11, 2.34], 3, 16), 19),
        b: (_side(2.245, 1.11, [0.79, 1.43], 5, 14), _side(0.0829, 2.54, [1.61, 3.61], 2, 17), 19)})
    # one run against its b0 twin: `nerfels compare` writes its label without the folder
    c0 = _compare(tmp_path / "b0.json", b, {a: (_side(2.0, 0.9, [0.8, 1.0], 14, 5, 0.064),
                                                _side(0.0458, 0.55, [0.46, 0.94], 14, 4, 0.031), 19)})
    monkeypatch.setattr(sys, "argv", ["bstK_table", "--pnp", cp, "--b0", c0, "--line", "0.75", str(b), str(a)])
    tab.main()
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| run | pairs | drift R / t |") and "0.75 line" in out[0]
    assert out[2] == ("| K-nrf24-b0-gt | 19 | 2.245 / 8.29 | 1.11 (0.79–1.43) / 2.54 (1.61–3.61) | above / above "
                      "| 5 / 2 of 19 | – | 3 of 3 | – |")
    # 8 CPU s over 4 pairs (the failed one counted: the run's whole cost a pair of the file)
    assert out[3] == ("| K-nrf24-bp-gt | 19 | 2.000 / 4.58 | 0.99 (0.70–1.22) / 1.40 (1.11–2.34) | inside / above "
                      "| 9 / 3 of 19 | 14 of 19 (0.064) / 14 of 18 (0.031) | 2 of 3 | 2.0 |")
