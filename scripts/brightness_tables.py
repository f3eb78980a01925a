"""docs/results.md §3.30's two tables in their final form, from the runs of /work/runs9/fb/run{3,4,5,6}.sh
(framebright; `none` from /work/runs9/base, the defaults from PnP from /work/wt-defaults/runs/d9/*-mean).

    python scripts/brightness_tables.py
"""
import json, sys
from pathlib import Path
import numpy as np
B, F, D = Path("/work/runs9/base"), Path("/work/runs9/fb"), Path("/work/wt-defaults/runs/d9")
SEQ = {"H": "HoloLens", "K": "redkitchen", "S": "room"}

def load(p):
    p = Path(p) / "results.json"
    if not p.exists(): return None
    d = json.loads(p.read_text())
    return {(x["ref"], x["query"]): x for x in d["pairs"]}, d.get("complete")

def errs(run, keys):
    return (np.array([run[k]["r_err_deg"] if run[k]["status"] == "ok" else np.inf for k in keys]),
            np.array([run[k]["t_err_m"] * 100 if run[k]["status"] == "ok" else np.inf for k in keys]))

def gain(run, keys):
    fb = [run[k].get("extras", {}).get("refine", {}).get("frame_brightness") for k in keys]
    fb = [np.asarray(b) for b in fb if b is not None]
    if not fb: return "–"
    g = np.median(np.stack([x[:, 0] for x in fb]), 0); b = np.median(np.stack([x[:, 1] for x in fb]), 0)
    return " ".join(f"{a:.2f}" for a in g) + " / " + " ".join(f"{a:+.3f}" for a in b)

print("| sequence (pairs) | method | brightness | drift R (deg) | t (cm) | x PnP R / t | > PnP R / t | nearer than `none` R / t | shared gain / bias |")
print("|---|---|---|---|---|---|---|---|---|")
for s, pnpdir in (("H", "H"), ("K", "K"), ("S", "S"), ("E", "S"), ("W", "S")):
    pnp, _ = load(B / f"{pnpdir}-pnp")
    keys = [k for k, p in pnp.items() if p["status"] == "ok"]
    for m in ("planar", "simulated", "nerfels"):
        base = (F / f"{s}-{m}-none") if s in "EW" else (B / f"{s}-{m}-gt")
        b = load(base)
        if b is None: continue
        for mode in ("none", "patch", "frame", "frame-rgb"):
            run = b if mode == "none" else load(F / f"{s}-{m}-{mode}")
            if run is None: continue
            run, complete = run
            if not complete: continue
            ks = [k for k in keys if k in run]
            pr, pt = errs(pnp, ks); r, t = errs(run, ks); br, bt = errs(b[0], ks)
            name = {"E": "room, planted exposure 1.3 / −0.05", "W": "room, planted white balance"}.get(s, SEQ.get(s))
            near = "–" if mode == "none" else f"{int((r < br).sum())} / {int((t < bt).sum())}"
            print(f"| {name} ({len(ks)}) | {m} | `{mode}` | {np.median(r):.3f} | {np.median(t):.2f} | "
                  f"{np.median(r)/np.median(pr):.2f} / {np.median(t)/np.median(pt):.2f} | {int((r > pr).sum())} / {int((t > pt).sum())} | "
                  f"{near} | {gain(run, ks)} |")
print()
print("| sequence (pairs) | method, preset | brightness | median R (deg) | t (cm) | change of PnP's R / t | worse than PnP R / t |")
print("|---|---|---|---|---|---|---|")
for s in "HKS":
    pnp, _ = load(B / f"{s}-pnp")
    keys = [k for k, p in pnp.items() if p["status"] == "ok"]
    pr, pt = errs(pnp, keys)
    print(f"| {SEQ[s]} ({len(keys)}) | PnP | – | {np.median(pr):.3f} | {np.median(pt):.2f} | – | – |")
    for m, preset, mode, path in (("planar", "fast", "none", D / f"{s.lower()}-planar-mean"),
                                  ("planar", "fast", "frame-rgb", F / f"{s}p-planar-fast-frame-rgb"),
                                  ("planar", "noise", "none", F / f"{s}p-planar-noise-none"),
                                  ("planar", "noise", "frame-rgb", F / f"{s}p-planar-noise-frame-rgb"),
                                  ("nerfels", "fast", "none", D / f"{s.lower()}-nerfels-mean"),
                                  ("nerfels", "fast", "frame-rgb", F / f"{s}p-nerfels-fast-frame-rgb")):
        run = load(path)
        if run is None: continue
        run = run[0]
        r, t = errs(run, keys)
        print(f"| {SEQ[s]} ({len(keys)}) | {m}, `{preset}` | `{mode}` | {np.median(r):.3f} | {np.median(t):.2f} | "
              f"{100*(np.median(r)/np.median(pr)-1):+.1f}% / {100*(np.median(t)/np.median(pt)-1):+.1f}% | "
              f"{int((r > pr).sum())} / {int((t > pt).sum())} |")
