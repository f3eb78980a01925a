"""A reference relative pose per pair from the two depth maps alone (docs/results.md §3.36):

    python scripts/reference_poses.py DATASET PAIRS.csv OUT.json [--max-pairs N] [--option key=value ...]

Each pair starts at the file's ground truth and is refined by point-to-plane ICP of the
reference depth onto the query depth (``nerfels.eval.reference_pose.refine_reference``;
``--option`` sets a ``ReferenceConfig`` field, e.g. ``voxel_m=0.02``).  OUT.json has the
shape of an eval run's results.json where the report scripts read it (``pairs[*]`` with
``ref``, ``query``, ``status`` ``ok``/``fallback``, ``T_query_ref``; ``t_err_m`` /
``r_err_deg`` are the reference's distance from the file's truth), plus ``T_gt`` and ICP's
``info`` per pair, so ``scripts/gt_floor.py floor DATA.npz --run ref=OUT.json`` certifies it
depth-free.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("pairs")
    p.add_argument("out")
    p.add_argument("--max-pairs", type=int, default=None)
    p.add_argument("--option", action="append", default=[], help="ReferenceConfig field=value")
    a = p.parse_args(argv)

    from nerfels.atomic import atomic_write
    from nerfels.data.pairs import read_pairs_csv
    from nerfels.data.readers import open_sequence
    from nerfels.errors import NerfelsError
    from nerfels.eval.reference_pose import ReferenceConfig, refine_reference
    from nerfels.geometry.numpy_ops import nearest_rigid, relative_pose

    fields = {f.name: f for f in dataclasses.fields(ReferenceConfig)}
    kw = {}
    for o in a.option:
        key, sep, value = o.partition("=")
        if not sep or key not in fields:
            raise SystemExit(f"--option {o!r}: expected FIELD=VALUE with FIELD one of {sorted(fields)}")
        default = getattr(ReferenceConfig(), key)
        try:
            kw[key] = (tuple(float(x) for x in value.split(",")) if isinstance(default, tuple)
                       else (value.lower() in ("1", "true", "yes")) if isinstance(default, bool) else type(default)(value))
        except ValueError:
            raise SystemExit(f"--option {o!r}: {value!r} is not a {type(default).__name__}") from None
    try:
        config = ReferenceConfig(**kw)
        seq = open_sequence(a.dataset)
        pairs = read_pairs_csv(a.pairs)[: a.max_pairs]
    except (NerfelsError, ValueError) as e:
        raise SystemExit(f"error: {e}") from None
    recs = []
    for pr in pairs:
        ref, query = seq[pr.ref], seq[pr.query]
        T_gt = relative_pose(nearest_rigid(ref.T_world_cam), nearest_rigid(query.T_world_cam))
        t0 = time.process_time()
        T, info = refine_reference(ref, query, T_gt, config)
        info.pop("config")
        info["cpu_s"] = time.process_time() - t0
        recs.append({"ref": pr.ref, "query": pr.query, "status": info["status"], "reason": info["message"],
                     "T_query_ref": T.tolist(), "T_gt": T_gt.tolist(), "t_err_m": info["shift_t_m"],
                     "r_err_deg": info["shift_r_deg"], "info": info})
        print(f"{pr.ref}->{pr.query}: {info['status']} shift {info['shift_r_deg']:.3f} deg / "
              f"{100 * info['shift_t_m']:.2f} cm, fitness {info.get('fitness', float('nan')):.2f}, "
              f"sigma_r {max(info.get('sigma_r_deg', [float('nan')])):.4f} deg, reverse "
              f"{info.get('reverse_r_deg', float('nan')):.3f} deg / {100 * info.get('reverse_t_m', float('nan')):.2f} cm "
              f"{info['message']}", flush=True)
    ok = [r for r in recs if r["status"] == "ok"]
    med = lambda xs: float(np.median(xs)) if xs else float("nan")  # noqa: E731
    summary = {"n_pairs": len(recs), "n_ok": len(ok), "median_shift_r_deg": med([r["r_err_deg"] for r in ok]),
               "median_shift_t_m": med([r["t_err_m"] for r in ok]),
               "median_reverse_r_deg": med([r["info"]["reverse_r_deg"] for r in ok if "reverse_r_deg" in r["info"]]),
               "median_reverse_t_m": med([r["info"]["reverse_t_m"] for r in ok if "reverse_t_m" in r["info"]])}
    with atomic_write(a.out) as f:
        json.dump({"dataset": str(a.dataset), "pairs_file": str(a.pairs), "method": "reference-icp",
                   "config": dataclasses.asdict(config), "complete": True, "pairs": recs, "summary": summary}, f, indent=1)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
