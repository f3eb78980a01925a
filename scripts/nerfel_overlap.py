"""How many Nerfel spheres a query ray of a ``nerfels`` run meets (docs/results.md §3.33's cost note).

For the first pairs of each eval run given: the selected reference centres
(``extras.selected``) lifted with the reference depth, moved into the query by the run's
final pose, each one's ``patch_size x patch_size`` query pixels (``patch_pixels``), and the
candidate (ray, sphere) pairs of the renderer (``render.volume._candidate_pairs``) per ray.

    python scripts/nerfel_overlap.py DATASET RUN [RUN ...] [--pairs 4] [--radius 0.3] [--patch-size 16]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from nerfels.data import open_sequence
from nerfels.geometry.camera import PinholeCamera
from nerfels.render.volume import _candidate_pairs
from nerfels.solve.nerfel_patches import patch_pixels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--radius", type=float, default=0.3)
    ap.add_argument("--patch-size", type=int, default=16)
    args = ap.parse_args()
    seq = open_sequence(args.dataset)
    for run in args.runs:
        out = []
        for p in json.load(open(f"{run}/results.json"))["pairs"]:
            if p["status"] != "ok":
                continue
            ref, query = seq[p["ref"]], seq[p["query"]]
            u, v = np.round(np.asarray(p["extras"]["selected"], float)).astype(int).T
            z = ref.depth[v, u]
            K = np.asarray(ref.K)
            X = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
            T = np.asarray(p["T_query_ref"])
            Xq = X @ T[:3, :3].T + T[:3, 3]
            cam = PinholeCamera.from_K(query.K, query.width, query.height)
            uv = torch.from_numpy(patch_pixels(Xq, args.radius, cam, args.patch_size))
            _, d = cam.rays(uv.reshape(-1, 2), normalize=False)
            T_nc = torch.eye(4, dtype=torch.float64).repeat(len(Xq), 1, 1)
            T_nc[:, :3, 3] = -torch.from_numpy(Xq)
            ray_index, _ = _candidate_pairs(T_nc, torch.zeros_like(d), d, args.radius)
            out.append(len(ray_index) / d.shape[0])
            if len(out) >= args.pairs:
                break
        print(f"{run}: spheres a ray meets, per pair: {np.round(out, 2).tolist()}")


if __name__ == "__main__":
    main()
