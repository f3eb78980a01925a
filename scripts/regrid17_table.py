"""The tables of docs/results.md §3.74 (regridding the patches), from runs' results.json.

  python scripts/regrid17_table.py ends LABEL=GT0,PNP0,GTK,PNPK ... [--pnp LABEL=PNPRUN ...]
      per row, over the pairs all four runs solved: the median distance between the
      from-truth and the from-PnP ends without regridding (GT0, PNP0) and with it (GTK,
      PNPK) (rotation angle of A B^-1 in degrees / camera-centre distance in cm, as
      /work/notes/agree.py), each run's median error (deg / cm, results.json), the regrid
      runs' median rounds, their stop reasons and the CPU seconds of each regrid run
      (RUN.time and RUN.time.STAGE, user + system);
  python scripts/regrid17_table.py ratio NAME CMP_PNP CMP_TWIN
      one row from two `nerfels compare --baseline` folders: the ratio to PnP and to the
      regrid=0 twin (90% interval), nearer / farther with the sign p.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections import Counter
from pathlib import Path

import numpy as np


def load(run: str) -> dict:
    """``{(ref, query): pair}`` of a run's solved pairs."""
    doc = json.loads((Path(run) / "results.json").read_text())
    return {(p["ref"], p["query"]): p for p in doc["pairs"] if p["status"] == "ok"}


def distance(A, B) -> tuple[float, float]:  # [4, 4] T_query_ref each -> (deg, cm)
    """Rotation angle of ``A B^-1`` (degrees) and the distance between the two poses' camera
    centres ``-R^T t`` (cm): agree.py's measures."""
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    D = A @ np.linalg.inv(B)
    c = np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)
    ca, cb = -A[:3, :3].T @ A[:3, 3], -B[:3, :3].T @ B[:3, 3]
    return float(np.degrees(np.arccos(c))), float(100 * np.linalg.norm(ca - cb))


def cpu_seconds(run: str) -> float | None:
    """User + system seconds of ``RUN.time`` and every ``RUN.time.STAGE`` (``/usr/bin/time -v``;
    ``runs.sh``'s ``evp`` writes one per stage), None without any."""
    base = Path(str(run).rstrip("/"))
    paths = sorted(base.parent.glob(base.name + ".time*"))
    if not paths:
        return None
    total = 0.0
    for path in paths:
        for line in path.read_text().splitlines():
            if "User time" in line or "System time" in line:
                total += float(line.split(":")[-1])
    return total


def ends_row(label: str, gt0: str, pnp0: str, gtk: str, pnpk: str) -> dict:
    runs = [load(r) for r in (gt0, pnp0, gtk, pnpk)]
    keys = sorted(set.intersection(*[set(r) for r in runs]))
    med = statistics.median

    def apart(a, b):
        d = [distance(a[k]["T_query_ref"], b[k]["T_query_ref"]) for k in keys]
        return med(x[0] for x in d), med(x[1] for x in d)

    err = [(med(r[k]["r_err_deg"] for k in keys), 100 * med(r[k]["t_err_m"] for k in keys)) for r in runs]
    rounds, stops = [], Counter()
    for r in runs[2:]:
        for k in keys:
            rg = r[k].get("extras", {}).get("regrid", {})
            rounds.append(rg.get("n_rounds", 0))
            stops[rg.get("stop", "")] += 1
    return {"label": label, "pairs": len(keys), "apart0": apart(runs[0], runs[1]), "apartk": apart(runs[2], runs[3]),
            "err": err, "rounds": med(rounds) if rounds else 0, "max_rounds": max(rounds, default=0),
            "stops": dict(stops), "cpu": [cpu_seconds(gtk), cpu_seconds(pnpk)],
            "moved_gt": apart(runs[0], runs[2]), "moved_pnp": apart(runs[1], runs[3])}


def fmt_ends(rows: list[dict]) -> str:
    out = ["| set | pairs | ends apart, regrid=0 R / t | ends apart, regrid R / t | from truth: error regrid=0 -> "
           "regrid | from PnP: error regrid=0 -> regrid | regrid moved the from-truth / from-PnP end | rounds "
           "(median, max) | stops | CPU s (gt, pnp) |", "|" + "---|" * 10]
    for r in rows:
        e = r["err"]
        cpu = ", ".join("–" if c is None else f"{c:.0f}" for c in r["cpu"])
        stops = ", ".join(f"{k or 'none'} {v}" for k, v in sorted(r["stops"].items()))
        out.append(f"| {r['label']} | {r['pairs']} | {r['apart0'][0]:.3f} / {r['apart0'][1]:.2f} | "
                   f"**{r['apartk'][0]:.3f} / {r['apartk'][1]:.2f}** | {e[0][0]:.3f} / {e[0][1]:.2f} -> "
                   f"{e[2][0]:.3f} / {e[2][1]:.2f} | {e[1][0]:.3f} / {e[1][1]:.2f} -> {e[3][0]:.3f} / {e[3][1]:.2f} | "
                   f"{r['moved_gt'][0]:.3f} / {r['moved_gt'][1]:.2f}, {r['moved_pnp'][0]:.3f} / {r['moved_pnp'][1]:.2f} | "
                   f"{r['rounds']:g}, {r['max_rounds']} | {stops} | {cpu} |")
    return "\n".join(out)


def paired(cmp_dir: str) -> dict:
    """The first compared run's paired figures of a ``nerfels compare --baseline`` folder."""
    return json.loads((Path(cmp_dir) / "compare.json").read_text())["paired"]["runs"][0]


def ratio_row(name: str, cmp_pnp: str, cmp_twin: str) -> str:
    def part(p, axis):
        a = p[axis]
        lo, hi = a["ratio_ci"]
        return (f"{a['ratio']:.2f} ({lo:.2f}–{hi:.2f})", f"{a['nearer']}/{a['farther']} (p {a['sign_p']:.2g})")

    a, b = paired(cmp_pnp), paired(cmp_twin)
    (rp, np_r), (tp, np_t) = part(a, "r"), part(a, "t")
    (rb, nb_r), (tb, nb_t) = part(b, "r"), part(b, "t")
    med_r, med_t = a["r"]["median_other"], 100 * a["t"]["median_other"]
    return (f"| {name} | {a['n_pairs']} | {med_r:.3f} / {med_t:.2f} | {rp} / {tp} | {np_r}, {np_t} | {rb} / {tb} | "
            f"{nb_r}, {nb_t} |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("ends")
    e.add_argument("rows", nargs="+", help="LABEL=GT0,PNP0,GTK,PNPK")
    r = sub.add_parser("ratio")
    r.add_argument("name")
    r.add_argument("cmp_pnp")
    r.add_argument("cmp_twin")
    args = ap.parse_args(argv)
    if args.cmd == "ends":
        rows = []
        for spec in args.rows:
            label, runs = spec.split("=", 1)
            parts = runs.split(",")
            if len(parts) != 4:
                raise SystemExit(f"{spec}: expected LABEL=GT0,PNP0,GTK,PNPK")
            rows.append(ends_row(label, *parts))
        print(fmt_ends(rows))
    else:
        print(ratio_row(args.name, args.cmp_pnp, args.cmp_twin))


if __name__ == "__main__":
    main()
