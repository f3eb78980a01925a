"""Per pair: does a run's drift from the truth grow with the Nerfels' depth error?
(docs/results.md §3.54).

Reads ``scripts/bake_rays.py`` outputs (one JSON line a pair, ``vs_depth``: each field's
depth against the exact depth map on its rays with alpha > 0.95) and runs' ``results.json``,
joins them on ``(ref, query)`` and prints Spearman's rho (scipy.stats.spearmanr, two-sided p)
between each depth measure and each run's rotation / translation error.

    python scripts/invdepth_perpair.py rays-depth.jsonl [rays-ref.jsonl ...] \
        --run bake-gt=.../bake-gt/results.json --run bc-gt=.../bc-gt/results.json [--table] [--cross]
    python scripts/invdepth_perpair.py --same NEW/results.json OLD/results.json   # a rerun's poses
    python scripts/invdepth_perpair.py --subset RUN/results.json PAIRS.csv OUT/results.json

A measure ``FIELD.KEY`` is ``vs_depth[FIELD][KEY]`` (``absmed_mm``, ``med_mm``, ``within_5mm``);
a field found in several files is taken from the first.  ``--table`` also prints every pair.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from nerfels.atomic import atomic_write

MEASURES = ("mlp.absmed_mm", "mlp.med_mm", "mlp.within_5mm", "bake.absmed_mm", "bake.med_mm",
            "ref:mlp.absmed_mm", "ref:mlp.med_mm", "ref:bake.absmed_mm")


def load_rays(paths: list[str]) -> dict[tuple[str, str], dict[str, dict]]:
    """``(ref, query) -> {field: vs_depth entry}``, the first file holding a field winning."""
    out: dict[tuple[str, str], dict[str, dict]] = {}
    for p in paths:
        for line in Path(p).read_text().splitlines():
            if not line.strip():
                continue
            rec = json.loads(line)
            d = out.setdefault((rec["ref"], rec["query"]), {})
            for field, v in rec.get("vs_depth", {}).items():
                d.setdefault(field, v)
    return out


def load_run(path: str) -> dict[tuple[str, str], tuple[float, float]]:
    """``(ref, query) -> (R deg, t cm)`` of the solved pairs of a ``results.json``."""
    res = json.loads(Path(path).read_text())
    return {(p["ref"], p["query"]): (float(p["r_err_deg"]), 100.0 * float(p["t_err_m"]))
            for p in res["pairs"] if p.get("status") == "ok"}


def load_fall(spec: str) -> tuple[str, dict[tuple[str, str], float]]:
    """``NAME=PROFILE.jsonl:FIELD`` (``scripts/bake_profile.py``'s output) -> ``(NAME, (ref, query) ->
    1 - cost(s = 1) / cost(s = 0))``: how far the field's cost falls from the truth to the run's end."""
    name, sep, rest = spec.partition("=")
    path, sep2, field = rest.rpartition(":")
    if not sep or not sep2:
        sys.exit(f"--fall {spec!r}: expected NAME=PROFILE.jsonl:FIELD")
    out = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            prof = rec["profiles"][field]
            out[(rec["ref"], rec["query"])] = 1.0 - prof[rec["s"].index(1.0)] / prof[rec["s"].index(0.0)]
    return name, out


def measure(d: dict[str, dict], name: str) -> float:
    field, key = name.rsplit(".", 1)
    v = d.get(field, {}).get(key)
    return float("nan") if v is None else float(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rays", nargs="*")
    ap.add_argument("--subset", nargs=3, metavar=("RESULTS", "PAIRS", "OUT"),
                    help="write OUT: RESULTS' results.json cut to the pairs of the PAIRS csv, and exit")
    ap.add_argument("--same", nargs=2, metavar=("NEW", "OLD"),
                    help="two results.json: the largest R / t difference on the pairs NEW holds, and exit")
    ap.add_argument("--run", action="append", default=[], help="NAME=results.json")
    ap.add_argument("--measure", action="append", help=f"FIELD.KEY (default {', '.join(MEASURES)})")
    ap.add_argument("--fall", action="append", default=[],
                    help="NAME=PROFILE.jsonl:FIELD: also each depth measure against the field's cost fall")
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--cross", action="store_true", help="also Spearman's rho between every two runs' errors")
    a = ap.parse_args(argv)
    if a.subset:
        src, pairs_csv, dst = a.subset
        res = json.loads(Path(src).read_text())
        with open(pairs_csv, newline="") as f:
            want = [(r["ref"], r["query"]) for r in csv.DictReader(f)]
        have = {(p["ref"], p["query"]): p for p in res["pairs"]}
        missing = [k for k in want if k not in have]
        if missing:
            sys.exit(f"{src}: no pair {missing[0][0]} -> {missing[0][1]} of {pairs_csv}")
        res["pairs"] = [have[k] for k in want]
        res["pairs_file"] = str(pairs_csv)
        res.pop("summary", None)
        Path(dst).parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(dst) as f:
            f.write(json.dumps(res, indent=1))
        print(f"wrote {dst}: {len(want)} pairs of {src}")
        return 0
    if a.same:
        new, old = (load_run(p) for p in a.same)
        missing = [k for k in new if k not in old]
        if missing:
            sys.exit(f"{a.same[1]}: no solved pair {missing[0]}")
        dr = max(abs(new[k][0] - old[k][0]) for k in new)
        dt = max(abs(new[k][1] - old[k][1]) for k in new)
        print(f"{a.same[0]} against {a.same[1]}: {len(new)} pairs, largest difference {dr:.2e} deg / {dt:.2e} cm")
        return 0
    rays = load_rays(a.rays)
    runs = {}
    for spec in a.run:
        name, sep, path = spec.partition("=")
        if not sep:
            sys.exit(f"--run {spec!r}: expected NAME=results.json")
        runs[name] = load_run(path)
    measures = a.measure or list(MEASURES)
    print("| depth measure (median over pairs) | run | pairs | Spearman rho with R (p) | with t (p) |")
    print("|---|---|---|---|---|")
    for m in measures:
        for name, run in runs.items():
            keys = [k for k in rays if k in run and np.isfinite(measure(rays[k], m))]
            if len(keys) < 3:
                continue
            x = np.array([measure(rays[k], m) for k in keys])
            r = np.array([run[k][0] for k in keys])
            t = np.array([run[k][1] for k in keys])
            rr, pr = spearmanr(x, r)
            rt, pt = spearmanr(x, t)
            print(f"| {m} ({np.median(x):.2f}) | {name} | {len(keys)} | {rr:+.2f} ({pr:.2g}) | {rt:+.2f} ({pt:.2g}) |")
    falls = dict(load_fall(f) for f in a.fall)
    if falls:
        print("\n| depth measure | cost fall, truth to the run's end (median) | pairs | Spearman rho (p) |")
        print("|---|---|---|---|")
        for m in measures:
            for name, fall in falls.items():
                keys = [k for k in rays if k in fall and np.isfinite(measure(rays[k], m))]
                if len(keys) < 3:
                    continue
                rho, p = spearmanr([measure(rays[k], m) for k in keys], [fall[k] for k in keys])
                print(f"| {m} | {name} ({100 * np.median([fall[k] for k in keys]):.2f}%) | {len(keys)} | {rho:+.2f} ({p:.2g}) |")
    if a.cross:
        names = list(runs)
        print("\n| run | run | pairs | Spearman rho of R (p) | of t (p) |")
        print("|---|---|---|---|---|")
        for i, n1 in enumerate(names):
            for n2 in names[i + 1:]:
                keys = [k for k in runs[n1] if k in runs[n2]]
                rr, pr = spearmanr([runs[n1][k][0] for k in keys], [runs[n2][k][0] for k in keys])
                rt, pt = spearmanr([runs[n1][k][1] for k in keys], [runs[n2][k][1] for k in keys])
                print(f"| {n1} | {n2} | {len(keys)} | {rr:+.2f} ({pr:.2g}) | {rt:+.2f} ({pt:.2g}) |")
    if a.table:
        names = list(runs)
        print("\n| pair | " + " | ".join(measures) + " | " + " | ".join(f"{n} R / t" for n in names) + " |")
        print("|---" * (1 + len(measures) + len(names)) + "|")
        for k in rays:
            cells = [f"{measure(rays[k], m):.2f}" for m in measures]
            cells += [f"{runs[n][k][0]:.3f} / {runs[n][k][1]:.2f}" if k in runs[n] else "–" for n in names]
            print(f"| {k[0][-3:]}->{k[1][-3:]} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
