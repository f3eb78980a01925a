"""The depth noise behind `nerfels degrade --preset depth-noise` (docs/results.md §3.41): plane residuals
in 5x5 windows (a quadratic surface fitted, windows spanning > 5% depth skipped), their median sd in
six depth bins fitted by sd = a + b z^2, and the hole rate within K px of a depth step.

    python scripts/depth_noise_stats.py "../shared/data/hololens-000/depth/*.png" 10 0.001   # GLOB STRIDE UNITS_TO_M [K]
"""
import glob, sys, json
import numpy as np, cv2
files = sorted(glob.glob(sys.argv[1]))[::int(sys.argv[2])][:12]
scale = float(sys.argv[3])  # depth units -> metres
K = int(sys.argv[4]) if len(sys.argv) > 4 else 2
zs, sds, res = [], [], {}
near_hole, far_hole, n_near, n_far = 0, 0, 0, 0
lsb = []
for f in files:
    d = cv2.imread(f, -1).astype(np.float64) * scale
    H, W = d.shape
    w = 5
    vv, uu = np.mgrid[0:w, 0:w]
    A = np.stack([np.ones(w * w), uu.ravel() - 2, vv.ravel() - 2, (uu.ravel() - 2) ** 2, (vv.ravel() - 2) ** 2, (uu.ravel()-2)*(vv.ravel()-2)], 1)
    P = A @ np.linalg.pinv(A)
    for v0 in range(0, H - w, w):
        for u0 in range(0, W - w, w):
            z = d[v0:v0 + w, u0:u0 + w].ravel()
            if (z <= 0).any() or z.max() - z.min() > 0.05 * z.mean():
                continue
            r = z - P @ z
            zs.append(z.mean()); sds.append(np.sqrt((r ** 2).sum() / (w * w - 6)))
    valid = d > 0
    # depth steps: relative jump > 10% between 4-neighbours (both valid)
    step = np.zeros_like(valid)
    for a, b, sl_a, sl_b in [(d[:, 1:], d[:, :-1], (slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                             (d[1:], d[:-1], (slice(1, None), slice(None)), (slice(None, -1), slice(None)))]:
        j = (a > 0) & (b > 0) & (np.abs(a - b) > 0.1 * np.minimum(a, b))
        step[sl_a] |= j; step[sl_b] |= j
    near = cv2.dilate(step.astype(np.uint8), np.ones((2 * K + 1, 2 * K + 1), np.uint8)) > 0
    near_hole += (~valid & near).sum(); n_near += near.sum()
    far_hole += (~valid & ~near).sum(); n_far += (~near).sum()
    vals = np.unique(d[valid]); lsb.append(np.diff(vals).min())
zs, sds = np.array(zs), np.array(sds)
bins = np.quantile(zs, np.linspace(0, 1, 7))
rows = []
for lo, hi in zip(bins[:-1], bins[1:]):
    m = (zs >= lo) & (zs < hi)
    rows.append((float(np.median(zs[m])), float(np.median(sds[m])), int(m.sum())))
zc = np.array([r[0] for r in rows]); sc = np.array([r[1] for r in rows])
a, b = np.linalg.lstsq(np.stack([np.ones_like(zc), zc ** 2], 1), sc, rcond=None)[0]
print(json.dumps({"files": len(files), "bins (z m, median sd m, windows)": rows, "fit sigma = a + b z^2": [a, b],
                  "hole rate near steps (k=%d px)" % K: near_hole / n_near, "hole rate elsewhere": far_hole / n_far,
                  "share of pixels near steps": n_near / (n_near + n_far), "smallest depth step (m)": float(min(lsb))}, indent=1))
