"""Do two sets of per-frame pose corrections agree? (docs/results.md §3.84)

    python scripts/crops20_agree.py A B

Each of A, B: a model trained with ``--frame-pose-lr`` (its learnt twists, the frames with
training crops) or a ``scripts/crops20_fit.py --json`` file (§3.38's fit from the matches).
On the frames both cover, each set's mean twist over them removed: the median size of each
(deg / cm), the cosine between the two rotation corrections per frame (median, how many > 0),
the correlation over the frames per component (wx wy wz tx ty tz) and of the rotations pooled.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def corrections(path: str) -> dict[str, np.ndarray]:
    """``{frame: twist [6]}`` (rad, m; ``T_world_cam Exp(xi)``) from a model or a fit file."""
    if path.endswith(".json"):
        return {n: np.asarray(x, np.float64) for n, x in json.load(open(path))["xi"].items()}
    from nerfels.train.frame_poses import read_frame_poses

    fc = read_frame_poses(path)
    if fc is None:
        raise SystemExit(f"{path}: trained without frame corrections (--frame-pose-lr)")
    return {n: fc.twist[i] for i, n in enumerate(fc.frame_names) if fc.observed[i]}


def agree(a: dict, b: dict) -> dict:
    names = sorted(set(a) & set(b))
    A = np.array([a[n] for n in names])
    B = np.array([b[n] for n in names])
    A, B = A - A.mean(0), B - B.mean(0)
    ra, rb = A[:, :3], B[:, :3]
    cos = (ra * rb).sum(1) / np.maximum(np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1), 1e-30)
    return {"n_frames": len(names),
            "a_rot_deg": float(np.degrees(np.median(np.linalg.norm(ra, axis=1)))),
            "a_t_cm": float(100 * np.median(np.linalg.norm(A[:, 3:], axis=1))),
            "b_rot_deg": float(np.degrees(np.median(np.linalg.norm(rb, axis=1)))),
            "b_t_cm": float(100 * np.median(np.linalg.norm(B[:, 3:], axis=1))),
            "cos_median": float(np.median(cos)), "cos_positive": int((cos > 0).sum()),
            "corr": [float(np.corrcoef(A[:, k], B[:, k])[0, 1]) for k in range(6)],
            "corr_rot_pooled": float(np.corrcoef(ra.ravel(), rb.ravel())[0, 1])}


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        raise SystemExit(__doc__)
    r = agree(corrections(argv[0]), corrections(argv[1]))
    print(f"{argv[0]} against {argv[1]}: {r['n_frames']} frames; sizes {r['a_rot_deg']:.3f} deg / {r['a_t_cm']:.2f} cm and "
          f"{r['b_rot_deg']:.3f} / {r['b_t_cm']:.2f}; cosine of the rotation corrections median {r['cos_median']:+.2f} "
          f"({r['cos_positive']} of {r['n_frames']} > 0); correlation wx/wy/wz/tx/ty/tz "
          + "/".join(f"{c:+.2f}" for c in r["corr"]) + f", rotations pooled {r['corr_rot_pooled']:+.2f}")
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
