"""docs/results.md §3.74's exact-data control: the oracle (`simulated`, 6 patches of 16 x 16,
photometric only, `preset=noise`) on the exact textured wall of the tests
(`tests/solve/conftest.make_wall_pair(320, 240)`: exact depth, no noise), started at the truth
and 0.5 deg / 2 cm off it (`perturb_pose`, seed 7), with `regrid=0` and `regrid=3`, least
squares (`b0`, the configuration `tests/methods/test_regrid_method.py` asserts) and with `bp`
(`brightness=patch robust_photo=student-t`).  Prints each end's error against the truth, the
rounds and the distance between the two starts' ends (rotation angle / camera-centre gap, as
/work/notes/agree.py; the errors are the harness's).

  PYTHONPATH=$PWD python scripts/regrid17_wall.py            # about 30 CPU s
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests' wall fixture

from nerfels.geometry.numpy_ops import nearest_rigid, pose_errors_np  # noqa: E402
from nerfels.methods import MethodContext, get_method  # noqa: E402
from nerfels.methods.stages import GivenMatcher  # noqa: E402
from nerfels.solve.joint import perturb_pose  # noqa: E402
from tests.methods.test_refine_methods import WallMatches  # noqa: E402
from tests.solve.conftest import make_wall_pair  # noqa: E402

BASE = {"preset": "noise", "reprojection": False, "n_select": 6, "patch_size": 16, "ransac_px": 12,
        "accept_ambiguity_trials": 0}
CONFIGS = {"b0": {}, "bp": {"brightness": "patch", "robust_photo": "student-t"}}


def centre_distance(A, B) -> tuple[float, float]:  # [4, 4] each -> (deg, cm), /work/notes/agree.py's
    D = A @ np.linalg.inv(B)
    c = np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)
    return float(np.degrees(np.arccos(c))), float(100 * np.linalg.norm(A[:3, :3].T @ A[:3, 3] - B[:3, :3].T @ B[:3, 3]))


def main() -> None:
    torch.set_num_threads(1)
    wall = make_wall_pair(320, 240)
    T_gt = nearest_rigid(wall.T_gt)
    starts = {"gt": T_gt, "off": perturb_pose(T_gt, 0.02, 0.5, 7)}
    print("| config | regrid | from the truth: error R / t | from the offset: error R / t | ends apart R / t | "
          "rounds (truth, offset) | stops |")
    print("|---|---|---|---|---|---|---|")
    for cname, extra in CONFIGS.items():
        for k in (0, 3):
            ends, rounds, stops = {}, [], []
            for name, T0 in starts.items():
                m = get_method("simulated", MethodContext(features="gt", initial_pose=T0,
                                                          matcher=GivenMatcher(WallMatches(wall)),
                                                          options={**BASE, **extra, "regrid": k}))
                r = m.estimate(wall.ref, wall.query)
                ends[name] = r.T_query_ref
                rg = r.extras.get("regrid", {})
                rounds.append(str(rg.get("n_rounds", 0)))
                stops.append(rg.get("stop", "–") or "–")
            err = {n: pose_errors_np(T, T_gt) for n, T in ends.items()}
            a, t = centre_distance(ends["gt"], ends["off"])
            print(f"| {cname} | {k} | {err['gt'][1]:.4f} / {100 * err['gt'][0]:.3f} | {err['off'][1]:.4f} / "
                  f"{100 * err['off'][0]:.3f} | {a:.4f} / {t:.3f} | {', '.join(rounds)} | {', '.join(stops)} |")


if __name__ == "__main__":
    main()
