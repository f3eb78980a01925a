"""The multi-view inversion's CPU cost per Nerfel against K (docs/results.md §3.83).

    python scripts/mview20_cost.py DATASET MODEL RUN [--pair N] [--nerfels M] [--views 1,3,5]

Inverts the first M Nerfels RUN's pair N selected (`extras.selected`, the reference depth at each)
with the `nerfels` method's own inversion config for MODEL, once per K of `--views`
(`nerfels.methods.nerfels.choose_views`, the pair's query and its window excluded), no memo, and prints the
thread CPU seconds per Nerfel and the views each got (one torch thread).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def main() -> None:
    from nerfels.geometry import PinholeCamera
    from nerfels.data.collection import open_dataset
    from nerfels.methods.nerfels import PATCH_DEFAULTS, inversion_config
    from nerfels.methods.nerfels import ViewConfig, ViewSource
    from nerfels.solve.inversion import invert_keypoints
    from nerfels.train import load_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("model")
    ap.add_argument("run")
    ap.add_argument("--pair", type=int, default=4)
    ap.add_argument("--nerfels", type=int, default=8)
    ap.add_argument("--views", default="1,3,5")
    a = ap.parse_args()
    torch.set_num_threads(1)
    seq, model = open_dataset(a.dataset), load_model(a.model)
    p = json.load(open(a.run))["pairs"][a.pair]
    ref, query = seq[p["ref"]], seq[p["query"]]
    xy = np.asarray(p["extras"]["selected"], np.float64)[: a.nerfels]
    z = np.array([ref.depth[int(round(v)), int(round(u))] for u, v in xy], np.float64)
    cam = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    up = torch.as_tensor(np.asarray(ref.T_world_cam, np.float64)[:3, :3].T[:, 1].copy())
    cfg = inversion_config(dict(PATCH_DEFAULTS), model)
    print(f"pair {p['ref']} -> {p['query']}, {len(xy)} Nerfels, inversion {cfg.to_dict()['iters']} steps of "
          f"{cfg.ray_budget} rays a view")
    for K in (int(k) for k in a.views.split(",")):
        views = None
        if K > 1:
            views = ViewSource(a.dataset, ViewConfig(views=K)).bind(ref, query, cam, cfg.crop_size, model.radius,
                                                                   cfg.antialias)
        t0 = time.thread_time()
        out = invert_keypoints(model, ref.rgb, ref.depth, cam, xy, z, cfg, up_cam=up, skip_unusable=True, views=views)
        cpu = time.thread_time() - t0
        n = sum(not isinstance(r, ValueError) for r in out)
        got = [len(views.used.get(i, [0])) for i in range(len(xy))] if views else [1] * len(xy)
        print(f"K = {K}: {cpu / max(n, 1):.3f} CPU s a Nerfel ({n} inverted), views {got}, mean {np.mean(got):.2f}")


if __name__ == "__main__":
    main()
