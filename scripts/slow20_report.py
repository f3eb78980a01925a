"""Tables of docs/results.md §3.85 from ``scripts/results_slow20.sh``'s files (``OUT``, default runs/sl20).

- ``calls``: the Python calls of the warm solves (cProfile) in two trees, by function, and those that differ;
- ``cg``: callgrind's instruction count of one warm defaults solve per tree, and the functions that differ most;
- ``ab``: the alternated runs' CPU seconds per warm solve (``slow20_defaults.py``) and the bench's medians;
- ``state``: what the process ran with in each tree, where it differs.
"""

from __future__ import annotations

import json
import re
import statistics
import subprocess
import sys
from pathlib import Path


def by_function(calls: dict) -> dict:
    """``{file:function: calls}`` (line numbers dropped: they move between commits)."""
    out: dict[str, int] = {}
    for key, (n, *_) in calls.items():
        f, _, fn = key.split(":", 2)
        if fn.startswith("<built-in method __new__") or "at 0x" in fn:  # addresses differ per process
            fn = fn.split(" at 0x")[0]
        out[f"{f}:{fn}"] = out.get(f"{f}:{fn}", 0) + n
    return out


def calls(out: Path) -> None:
    old, new = (by_function(json.loads((out / f"calls-{t}.calls.json").read_text())) for t in ("old", "new"))
    print(f"Python calls in the warm solves: old {sum(old.values())}, new {sum(new.values())} "
          f"({sum(new.values()) / sum(old.values()) - 1:+.2%})")
    keys = sorted(set(old) | set(new), key=lambda k: -abs(new.get(k, 0) - old.get(k, 0)))
    print("| function | old | new |\n|---|---|---|")
    for k in [k for k in keys if new.get(k, 0) != old.get(k, 0)][:12]:
        print(f"| `{k}` | {old.get(k, 0)} | {new.get(k, 0)} |")


def cg_functions(path: Path) -> dict[str, int]:
    text = subprocess.run(["callgrind_annotate", "--threshold=100", str(path)], capture_output=True, text=True,
                          check=True).stdout
    out = {}
    for line in text.splitlines():
        m = re.match(r"\s*([\d,]+) \(\s*[\d.]+%\)\s+(.*)$", line)
        if m and "PROGRAM TOTALS" not in m.group(2):
            name = m.group(2).split(" [")[0]
            out[name] = out.get(name, 0) + int(m.group(1).replace(",", ""))
    return out


def cg(out: Path) -> None:
    files = {t: sorted((out / f"cg-{t}").glob("cg.*.out.*")) for t in ("old", "new")}
    totals = {}
    for t, fs in files.items():
        for f in fs:
            label = next(l for l in f.read_text().splitlines() if l.startswith("desc: Trigger")).split(": ", 2)[-1]
            total = int(next(l for l in f.read_text().splitlines() if l.startswith("summary:")).split()[1])
            totals.setdefault(label, {})[t] = (total, f)
    print("| solve | old (6f18d38) Ir | new Ir | new / old |\n|---|---|---|---|")
    for label, d in totals.items():
        if "old" in d and "new" in d:
            print(f"| {label} | {d['old'][0]:,} | {d['new'][0]:,} | {d['new'][0] / d['old'][0]:.4f} |")
    for label, d in totals.items():
        if "old" in d and "new" in d:
            fo, fn = cg_functions(d["old"][1]), cg_functions(d["new"][1])
            keys = sorted(set(fo) | set(fn), key=lambda k: -abs(fn.get(k, 0) - fo.get(k, 0)))
            print(f"\n{label}: the functions whose count moved most (of {len(keys)})")
            print("| function | old Ir | new Ir |\n|---|---|---|")
            for k in keys[:10]:
                print(f"| `{k[:110]}` | {fo.get(k, 0):,} | {fn.get(k, 0):,} |")


def ab(out: Path) -> None:
    rows = {}
    for f in sorted((out / "ab").glob("*.json")):
        tree, _ = f.stem.split("-", 1)
        d = json.loads(f.read_text())
        rows.setdefault(tree, []).append(d)
    print("| tree | runs | warm defaults CPU s per solve (median of 3 pairs), each run | median | re-run CPU s (median) |")
    print("|---|---|---|---|---|")
    med = {}
    for tree, ds in rows.items():
        each = [statistics.median(r["cpu_seconds"] for r in d["runs"]) for d in ds]
        rr = [statistics.median(r["rerun"]["cpu_seconds"] for r in d["runs"]) for d in ds if "rerun" in d["runs"][0]]
        med[tree] = statistics.median(each)
        print(f"| {tree} | {len(ds)} | {' / '.join(f'{x:.3f}' for x in each)} | {med[tree]:.3f} | "
              f"{statistics.median(rr) if rr else float('nan'):.3f} |")
    if {"old", "new"} <= set(med):
        print(f"new / old: {med['new'] / med['old']:.3f}")
        total = {t: [sum(r["cpu_seconds"] for r in d["runs"]) for d in ds] for t, ds in rows.items()}
        lower = sum(n < o for o, n in zip(total["old"], total["new"]))
        print(f"CPU s of the 3 warm solves per run, median: old {statistics.median(total['old']):.3f}, "
              f"new {statistics.median(total['new']):.3f} (new / old "
              f"{statistics.median(total['new']) / statistics.median(total['old']):.3f}); new lower than the old run "
              f"before it in {lower} of {min(len(total['old']), len(total['new']))} alternations")
    poses = {tree: {json.dumps([r["T_query_ref"] for r in d["runs"]]) for d in ds} for tree, ds in rows.items()}
    print("poses: " + ("identical in every run of both trees" if len(set().union(*poses.values())) == 1
                       else "differ: " + ", ".join(f"{t} {len(p)} distinct" for t, p in poses.items())))
    bench = {}
    for f in sorted((out / "bench").glob("*.json")) if (out / "bench").is_dir() else []:
        tree = f.stem.split("-", 1)[0]
        p = json.loads(f.read_text())["results"]["pair"]
        bench.setdefault(tree, []).append(p)
    if bench:
        print("\n| tree | bench runs | `seconds` | `cpu_seconds` | stages (invert / bake / refine / features) | "
              "`paper_seconds` | `speedup` | errors R / t |\n|---|---|---|---|---|---|---|---|")
        for tree, ps in bench.items():
            s = " / ".join(f"{p['seconds']:.2f}" for p in ps)
            c = " / ".join(f"{p['cpu_seconds']:.2f}" for p in ps)
            st = " ; ".join("/".join(f"{p['stages'][k]:.2f}" for k in ("invert", "bake", "refine", "features"))
                            for p in ps)
            ps_ = " / ".join(f"{p['paper_seconds']:.2f}" for p in ps)
            sp = " / ".join(f"{p['speedup']:.2f}" for p in ps)
            e = {(round(p["errors"]["defaults"]["median_r_err_deg"], 6), round(p["errors"]["defaults"]["median_t_err_m"] * 100, 5))
                 for p in ps}
            print(f"| {tree} | {len(ps)} | {s} | {c} | {st} | {ps_} | {sp} | {e} |")


def state(out: Path) -> None:
    old, new = (json.loads((out / f"state-{t}.json").read_text())["state"] for t in ("old", "new"))
    for k in old:
        if k == "module_names":
            print(f"modules only in new: {sorted(set(new[k]) - set(old[k]))}; only in old: "
                  f"{sorted(set(old[k]) - set(new[k]))}")
        elif k == "environ":
            diff = {v for v in set(old[k]) | set(new[k]) if old[k].get(v) != new[k].get(v)}
            print(f"environ: {len(old[k])} variables, differing: "
                  + (", ".join(f"{v}={old[k].get(v)!r} / {new[k].get(v)!r}" for v in sorted(diff)) or "none"))
        else:
            print(f"{k}: {old[k]!r}" + ("" if old[k] == new[k] else f" / new {new[k]!r}"))


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/sl20")
    for part in sys.argv[2:] or ["state", "calls", "cg", "ab"]:
        print(f"\n## {part}")
        try:
            globals()[part](out)
        except FileNotFoundError as exc:
            print(f"(not run: {exc.filename})")
