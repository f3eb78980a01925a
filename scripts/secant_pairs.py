"""Two runs of the same pairs, pair by pair (docs/results.md §3.48): how far the second moved
each pair's pose from the first's, and whether the run that ends at the lower final
photometric cost is the one nearer the truth.

    python scripts/secant_pairs.py PLAIN_RUN OTHER_RUN [--moved-deg 0.01] [--moved-cm 0.05] [--cost-rtol 1e-4]

Reads each run's results.json (``nerfels eval --out``); pairs either run failed are left out
and counted. Prints one summary line per question; ``summarize`` returns the same as a dict.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path


def _pairs(run: str) -> dict:
    path = Path(run) / "results.json"
    try:
        data = json.loads(path.read_text())
        return {(p["ref"], p["query"]): p for p in data["pairs"]}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"secant_pairs: {path}: not a readable results.json ({e})")


def _photometric(p: dict) -> float:
    loss = p.get("extras", {}).get("loss_final")
    return float(loss["photometric"] if isinstance(loss, dict) else loss)


def summarize(plain: str, other: str, moved_deg: float = 0.01, moved_cm: float = 0.05,
              cost_rtol: float = 1e-4) -> dict:
    """Counts over the pairs both runs solved: ``n``, ``failed`` (left out), ``moved_r`` /
    ``moved_t`` (|change| above the thresholds), ``median_abs_dr_deg`` / ``max_abs_dr_deg`` and
    the same in cm, ``nearer_r`` / ``nearer_t`` (the second run's error below the first's), and
    over the pairs whose final photometric costs differ by more than ``cost_rtol`` (relative):
    ``lower`` / ``higher`` (the second run's cost below / above) with ``lower_nearer_r`` /
    ``lower_nearer_t`` / ``higher_nearer_r`` / ``higher_nearer_t``."""
    a, b = _pairs(plain), _pairs(other)
    missing = sorted(set(a) ^ set(b))
    if missing:
        raise SystemExit(f"secant_pairs: the runs hold different pairs, e.g. {missing[0][0]}-{missing[0][1]}")
    both = [k for k in a if a[k]["status"] == "ok" and b[k]["status"] == "ok"]
    dr = [b[k]["r_err_deg"] - a[k]["r_err_deg"] for k in both]
    dt = [(b[k]["t_err_m"] - a[k]["t_err_m"]) * 100 for k in both]
    out = {"n": len(both), "failed": len(a) - len(both),
           "moved_r": sum(abs(x) > moved_deg for x in dr), "moved_t": sum(abs(x) > moved_cm for x in dt),
           "median_abs_dr_deg": statistics.median(abs(x) for x in dr) if dr else float("nan"),
           "max_abs_dr_deg": max((abs(x) for x in dr), default=float("nan")),
           "median_abs_dt_cm": statistics.median(abs(x) for x in dt) if dt else float("nan"),
           "max_abs_dt_cm": max((abs(x) for x in dt), default=float("nan")),
           "nearer_r": sum(x < 0 for x in dr), "nearer_t": sum(x < 0 for x in dt)}
    for side in ("lower", "higher"):
        out.update({side: 0, f"{side}_nearer_r": 0, f"{side}_nearer_t": 0})
    for k, r, t in zip(both, dr, dt):
        ca, cb = _photometric(a[k]), _photometric(b[k])
        if abs(cb - ca) <= cost_rtol * abs(ca):
            continue
        side = "lower" if cb < ca else "higher"
        out[side] += 1
        out[f"{side}_nearer_r"] += r < 0
        out[f"{side}_nearer_t"] += t < 0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("plain")
    ap.add_argument("other")
    ap.add_argument("--moved-deg", type=float, default=0.01)
    ap.add_argument("--moved-cm", type=float, default=0.05)
    ap.add_argument("--cost-rtol", type=float, default=1e-4)
    args = ap.parse_args(argv)
    s = summarize(args.plain, args.other, args.moved_deg, args.moved_cm, args.cost_rtol)
    print(f"{s['n']} pairs both solved ({s['failed']} left out): moved > {args.moved_deg} deg on {s['moved_r']}, "
          f"> {args.moved_cm} cm on {s['moved_t']}; |dR| median {s['median_abs_dr_deg']:.4f} max "
          f"{s['max_abs_dr_deg']:.3f} deg, |dt| median {s['median_abs_dt_cm']:.3f} max {s['max_abs_dt_cm']:.2f} cm; "
          f"nearer R {s['nearer_r']}, t {s['nearer_t']}")
    print(f"final photometric cost lower on {s['lower']} (nearer R {s['lower_nearer_r']}, t {s['lower_nearer_t']}), "
          f"higher on {s['higher']} (nearer R {s['higher_nearer_r']}, t {s['higher_nearer_t']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
