"""Issue 21 item 2 (docs/results.md §3.21): the ``nerfels`` method's inversion by variant
on real pairs, side by side in one process, one torch thread.

For each pair the method runs its PnP and keypoint selection as in ``nerfels eval``
(the pair's seed, the match cache), and the reference crops it would invert are kept;
then every variant inverts the same crops.  Per variant: CPU seconds of the invert stage
(all pairs' Nerfels), the mean final photometric error on the reference crop (the
inversion's own fit, after the texture), and the **cross-view PSNR** of the inverted
Nerfels: each rendered (``render_crops``, the model's sampling) into the query's crop of
its sphere through the ground-truth relative pose, the squared error pooled over the
query crops' in-sphere pixels (the mask ``nerfels.eval.crossview`` uses).

    python scripts/fast_inversion.py DATASET PAIRS.csv MODEL.pt [--n N] [--match-cache DIR]
        [--variant NAME:k=v,k=v ...] [--profile NAME]

A variant is ``InversionConfig`` overrides of the method's default inversion config
(``inversion_config``); ``base`` (no overrides) is always run first.
"""
import sys
import time
from pathlib import Path

import numpy as np

from nerfels.numerics import set_threads

set_threads(1)
import torch  # noqa: E402

import nerfels.solve.inversion as inversion  # noqa: E402
from nerfels.data import open_sequence  # noqa: E402
from nerfels.data.pairs import pair_seed, read_pairs_csv  # noqa: E402
from nerfels.geometry.numpy_ops import relative_pose  # noqa: E402
from nerfels.methods import MethodContext, get_method  # noqa: E402
from nerfels.numerics import seed_global_rngs  # noqa: E402
from nerfels.render.crops import extract_crops  # noqa: E402
from nerfels.train.autodecoder import render_crops  # noqa: E402


def arg(name, default=None):
    return sys.argv[sys.argv.index(name) + 1] if name in sys.argv else default


def parse_value(v: str):
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return {"none": None, "true": True, "false": False}.get(v.lower(), v)


pos = [a for i, a in enumerate(sys.argv[1:], 1) if not a.startswith("--") and not sys.argv[i - 1].startswith("--")]
dataset, pairs_csv, model_path = pos[0], pos[1], Path(pos[2])
n_pairs = int(arg("--n", 5))
variants = {"base": {}}
for i, a in enumerate(sys.argv):
    if a == "--variant":
        name, _, spec = sys.argv[i + 1].partition(":")
        variants[name] = {k: parse_value(v) for k, v in (kv.split("=", 1) for kv in spec.split(",") if kv)}

seq = open_sequence(dataset)
pnp_memo = None
if arg("--match-cache"):
    from nerfels.methods.memo import PnPMemo

    pnp_memo = PnPMemo(root=arg("--match-cache"))


class Captured(Exception):
    pass


captured = []
original = inversion.invert_keypoints


def capture(model, rgb, depth, camera, xy, z, config, *, up_cam=None, **kw):
    captured.append(dict(model=model, rgb=rgb, depth=depth, camera=camera, xy=np.asarray(xy).copy(),
                         z=np.asarray(z).copy(), config=config, up=up_cam))
    raise Captured


method = get_method("nerfels", MethodContext(features="sift", model_path=model_path, pnp_memo=pnp_memo))
model = method.model
inversion.invert_keypoints = capture
pairs = []
for p in read_pairs_csv(pairs_csv)[:n_pairs]:
    seed_global_rngs(pair_seed(0, p.ref, p.query))
    ref, query = seq[p.ref], seq[p.query]
    n0 = len(captured)
    try:
        method.estimate(ref, query)
    except Captured:
        pass
    if len(captured) > n0:
        pairs.append((ref, query, captured[-1]))
inversion.invert_keypoints = original
print(f"{len(pairs)} pairs, {sum(len(c['xy']) for _, _, c in pairs)} Nerfels; base config "
      f"{ {k: getattr(pairs[0][2]['config'], k) for k in ('init', 'n_hypotheses', 'iters', 'ray_budget', 'n_coarse', 'texture_iters', 'depth_weight')} }",
      flush=True)


def query_view(ref, query, res, S):
    """``(squared error sum, masked pixels)`` of ``res`` rendered into the query's crop."""
    T_qr = relative_pose(ref.T_world_cam, query.T_world_cam)
    T_rq = np.linalg.inv(T_qr)
    cam_q = query.camera if hasattr(query, "camera") else None
    from nerfels.geometry import PinholeCamera

    cam_q = PinholeCamera.from_K(query.K, query.width, query.height)
    cr = extract_crops(query.rgb, query.depth, cam_q, T_rq, res.T_cam_nerfel.numpy()[None], float(model.radius), S)
    if not cr.ok[0] or not cr.mask[0].any():
        return 0.0, 0
    rgb, alpha, _ = render_crops(model.decoder, res.latent[None], cr.K_crop, cr.T_nerfel_cam, np.zeros(1, np.int64), S,
                                 model.render_config)
    b = float(model.config.background)
    pred = (rgb[0] + (1 - alpha[0][..., None]) * b).numpy().astype(np.float64)
    target = np.asarray(cr.rgb[0], np.float64) / 255.0
    m = np.asarray(cr.mask[0], bool)
    return float(((pred - target) ** 2)[m].sum() / 3), int(m.sum())


def run(cfg_changes):
    cpu, photo, loss, sq, npx, n = 0.0, [], [], 0.0, 0, 0
    for ref, query, c in pairs:
        cfg = c["config"].replace(**cfg_changes)
        c0 = time.process_time()
        res = original(c["model"], c["rgb"], c["depth"], c["camera"], c["xy"], c["z"], cfg, up_cam=c["up"],
                       skip_unusable=True)
        cpu += time.process_time() - c0
        for r in res:
            if isinstance(r, ValueError):
                continue
            n += 1
            photo.append(r.photometric_error)
            loss.append(r.loss_final)
            e, k = query_view(ref, query, r, cfg.crop_size)
            sq += e
            npx += k
    psnr = -10 * np.log10(sq / max(npx, 1))
    return dict(cpu=cpu, n=n, photo=float(np.mean(photo)), loss=float(np.mean(loss)), psnr=float(psnr))


# warm-up (first kernels)
c = pairs[0][2]
original(c["model"], c["rgb"], c["depth"], c["camera"], c["xy"][:1], c["z"][:1], c["config"], up_cam=c["up"])
print(f"{'variant':28s} {'CPU s':>7s} {'Nerfels':>7s} {'ref photo':>10s} {'loss':>9s} {'query PSNR':>10s}")
for name, ch in variants.items():
    r = run(ch)
    print(f"{name:28s} {r['cpu']:7.2f} {r['n']:7d} {r['photo']:10.5f} {r['loss']:9.5f} {r['psnr']:10.2f}  {ch}",
          flush=True)
if arg("--profile"):
    import cProfile
    import pstats

    ch = variants[arg("--profile")]
    pr = cProfile.Profile(time.process_time)
    ref, query, c = pairs[0]
    cfg = c["config"].replace(**ch)
    pr.runcall(original, c["model"], c["rgb"], c["depth"], c["camera"], c["xy"], c["z"], cfg, up_cam=c["up"],
               skip_unusable=True)
    pstats.Stats(pr).sort_stats("tottime").print_stats(30)
