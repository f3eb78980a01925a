"""docs/results.md §3.35: issue 20's goal 2 on the defaults, and a per-pair acceptance test.

    python scripts/goal2_report.py RUNS PREFIX [RUN ...] [--guard STATRUN:THRESHOLD ...]

``RUNS/PREFIX-pnp`` is the PnP run; each ``RUN`` a folder name under ``RUNS`` (``PREFIX-METHOD-CONFIG``,
the same pairs and cached matches), or all of ``PREFIX-*-*`` when none is named.  Per run:
medians over the pairs PnP solved, their change against PnP's, the pairs that end worse
than PnP, the CPU seconds of the whole eval (``RUNS/time.log``, ``/usr/bin/time``: user +
sys) and per pair (the run's CPU over its pairs, loading included).

``--guard`` adds, for every run of a method that has a calibrated run ``STATRUN`` (any
``photo_weight`` other than ``mean``: its results log ``photo_calibration`` at the start,
the PnP pose, which every run of the method on the sequence shares), the *guarded* row: on
each pair the run's pose where the two terms agree at the start (``chi2_terms``, the
photometric shift against the keypoints' within ``k_chi2 F^+ + F_r^+``, at most
``THRESHOLD``), PnP's pose elsewhere -- what ``JointConfig.accept=terms`` returns, read off
runs made without it.  ``STATRUN`` is a method's folder suffix pattern: ``chi2`` reads
``PREFIX-METHOD-chi2`` for each method.
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration_report import cpu, load  # noqa: E402


def start_stats(res: dict) -> dict:
    """``(ref, query) -> (chi2_terms, k_chi2, k_terms)`` at the start of a calibrated run."""
    out = {}
    for k, p in res.items():
        cal = (p.get("extras") or {}).get("refine", {}).get("photo_calibration")
        if cal:
            c = cal[0]
            out[k] = (float(c.get("chi2_terms", np.nan)), float(c.get("k_chi2", np.nan)), float(c.get("k_terms", np.nan)))
    return out


def row(name, keys, r_of, t_of, pnp, r0, t0, cpu_s, n_run, extra=""):
    r = np.median([r_of(k) for k in keys])
    t = np.median([t_of(k) for k in keys]) * 100
    worse_r = sum(r_of(k) > pnp[k]["r_err_deg"] + 1e-12 for k in keys)
    worse_t = sum(t_of(k) > pnp[k]["t_err_m"] + 1e-12 for k in keys)
    c = "–" if cpu_s is None else f"{cpu_s:.0f}"
    cp = "–" if cpu_s is None else f"{cpu_s / max(n_run, 1):.2f}"
    raised = int(r > r0 + 1e-12) + int(t > t0 + 1e-12)
    print(f"| {name} | {len(keys)} | {r:.4f} | {t:.3f} | {100 * (r / r0 - 1):+.1f}% / {100 * (t / t0 - 1):+.1f}% "
          f"| {raised} | {worse_r} / {worse_t} | {c} | {cp} |{extra}")
    return raised


def main() -> None:
    args = sys.argv[1:]
    guards = []
    while "--guard" in args:
        i = args.index("--guard")
        stat, thr = args[i + 1].split(":")
        guards.append((stat, float(thr)))
        del args[i:i + 2]
    root, prefix, names = Path(args[0]), args[1], args[2:]
    pnp = load(root / f"{prefix}-pnp")
    solved = [k for k, p in pnp.items() if p["status"] == "ok"]
    r0 = np.median([pnp[k]["r_err_deg"] for k in solved])
    t0 = np.median([pnp[k]["t_err_m"] for k in solved]) * 100
    print(f"{prefix}: PnP solved {len(solved)} of {len(pnp)} pairs; medians over those\n")
    head = ("| run | pairs | median R (°) | median t (cm) | change vs PnP R / t | medians raised | worse R / t than PnP "
            "| CPU s (run) | CPU s a pair |")
    print(head + (" accepted |" if guards else ""))
    print("|---|---|---|---|---|---|---|---|---|" + ("---|" if guards else ""))
    print(f"| pnp | {len(solved)} | {r0:.4f} | {t0:.3f} | – | – | – | – | – |" + (" – |" if guards else ""))
    if not names:
        names = sorted(p.name for p in root.glob(f"{prefix}-*-*") if (p / "results.json").exists())
    raised_total, raised_guarded = 0, {}
    for name in names:
        run = root / name
        if not (run / "results.json").exists() or '"complete": true' not in (run / "results.json").read_text():
            print(f"| {name} | not run (or incomplete) | | | | | | | |")
            continue
        res = load(run)
        keys = [k for k in solved if k in res]
        if not keys:
            continue
        c = cpu(root, run)
        raised_total += row(name, keys, lambda k: res[k]["r_err_deg"], lambda k: res[k]["t_err_m"], pnp, r0, t0, c,
                            len(res), " – |" if guards else "")
        method = name[len(prefix) + 1:].rsplit("-", 1)[0]
        for stat, thr in guards:
            srun = root / f"{prefix}-{method}-{stat}"
            if not (srun / "results.json").exists() or "\"complete\": true" not in (srun / "results.json").read_text():
                continue
            st = start_stats(load(srun))
            acc = {k: k in st and np.isfinite(st[k][0]) and st[k][0] <= thr for k in keys}
            n_acc = sum(acc.values())
            raised_guarded[(stat, thr)] = raised_guarded.get((stat, thr), 0) + row(f"{name}, guarded (chi2_terms <= {thr:g} at the start, from {srun.name})", keys,
                lambda k: res[k]["r_err_deg"] if acc[k] else pnp[k]["r_err_deg"],
                lambda k: res[k]["t_err_m"] if acc[k] else pnp[k]["t_err_m"], pnp, r0, t0, None, len(res),
                f" {n_acc} of {len(keys)} |")
    print(f"\nmedians raised over the unguarded runs listed: {raised_total}")
    for (stat, thr), n in raised_guarded.items():
        print(f"medians raised over their guarded rows (chi2_terms <= {thr:g}, from the {stat} runs): {n}")


if __name__ == "__main__" and sys.argv[1:2] != ["--compact"]:
    main()


def compact(argv: list[str]) -> None:
    """``python scripts/goal2_report.py --compact RUNS THRESHOLD PREFIX:METHOD ...``: one line per
    method and sequence: the change of PnP's medians under ``mean`` (the default) and ``chi2``,
    each unguarded and guarded (``chi2_terms <= THRESHOLD`` at the start, from the ``chi2``
    run), with the pairs accepted and the medians raised."""
    root, thr = Path(argv[0]), float(argv[1])
    print("| sequence | method | `mean` | `mean`, guarded | `chi2` | `chi2`, guarded | accepted |")
    print("|---|---|---|---|---|---|---|")
    totals = [0, 0, 0, 0]
    for item in argv[2:]:
        prefix, method = item.split(":")
        pnp = load(root / f"{prefix}-pnp")
        solved = [k for k, p in pnp.items() if p["status"] == "ok"]
        r0 = np.median([pnp[k]["r_err_deg"] for k in solved])
        t0 = np.median([pnp[k]["t_err_m"] for k in solved])
        st = start_stats(load(root / f"{prefix}-{method}-chi2"))
        acc = {k: k in st and np.isfinite(st[k][0]) and st[k][0] <= thr for k in solved}
        cells = []
        for i, (cfg, guarded) in enumerate((("mean", False), ("mean", True), ("chi2", False), ("chi2", True))):
            res = load(root / f"{prefix}-{method}-{cfg}")
            pick = (lambda k: res[k] if (acc[k] or not guarded) else pnp[k])
            r = np.median([pick(k)["r_err_deg"] for k in solved])
            t = np.median([pick(k)["t_err_m"] for k in solved])
            raised = int(r > r0 + 1e-12) + int(t > t0 + 1e-12)
            totals[i] += raised
            cells.append(f"{100 * (r / r0 - 1):+.1f}% / {100 * (t / t0 - 1):+.1f}%" + (" (raised)" * bool(raised)))
        print(f"| {prefix} ({len(solved)}) | {method} | " + " | ".join(cells) + f" | {sum(acc.values())} of {len(solved)} |")
    print(f"| medians raised | | {totals[0]} | {totals[1]} | {totals[2]} | {totals[3]} | |")


if __name__ == "__main__" and sys.argv[1:2] == ["--compact"]:
    compact(sys.argv[2:])
