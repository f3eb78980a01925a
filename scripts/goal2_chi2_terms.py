"""docs/results.md §3.35: the terms' disagreement chi2_terms at the PnP start, by sequence and method, from the chi2 runs
under runs/d9 (python scripts/goal2_chi2_terms.py)."""
import json, numpy as np, os
print("| sequence | method | pairs | median `chi2_terms` | pairs above 12.59 | median `k_chi2` |")
print("|---|---|---|---|---|---|")
for s in ('h','k','s','s18','w'):
    if not os.path.exists(f'runs/d9/{s}-pnp/results.json'): continue
    pnp={(p['ref'],p['query']):p for p in json.load(open(f'runs/d9/{s}-pnp/results.json'))['pairs']}
    for m in ('colour','planar','simulated','nerfels'):
        f=f'runs/d9/{s}-{m}-chi2/results.json'
        if not os.path.exists(f) or '"complete": true' not in open(f).read(): continue
        c=[p['extras']['refine']['photo_calibration'][0] for p in json.load(open(f))['pairs'] if pnp[(p['ref'],p['query'])]['status']=='ok']
        x=np.array([e['chi2_terms'] for e in c]); k=np.array([e['k_chi2'] for e in c])
        print(f"| {s} | {m} | {len(x)} | {np.median(x):.1f} | {(x>12.59).sum()} | {np.median(k):.1f} |")
