"""Before/after check of the solvers (issue #11's optimiser layer, issue #23's one solver
interface, ``nerfels.solve.problem``): the users of Adam -- the joint refinement, the
Nerfel inversion (one Nerfel and a batch) and the iNeRF baseline -- and the joint LM
give bit-identical poses and histories; so does the ``direct`` method's LM (ported onto
the same interface in session 8).

    .venv/bin/python scripts/optim_bit_identity.py save /tmp/optim-before.npz   # on the old code
    .venv/bin/python scripts/optim_bit_identity.py check /tmp/optim-before.npz  # on the new code

A third argument keeps the problems whose key starts with it (``... check FILE direct``).

``check`` prints one line per array and exits 1 on any difference (``np.array_equal``,
not a tolerance).  Problems: the analytic wall pair of tests/solve/conftest.py (planar
patches, Adam under three configurations, LM under the noise preset), the closed-form
plane Nerfel of tests/solve/test_inversion.py (cpu preset, and every pixel without
pruning), three crops of it inverted in one batch (tests/solve/test_inversion_batched.py), the analytic room of tests/methods/test_inerf_method.py (two seeds),
and ``methods.direct.align`` on the synthetic room pair of tests/methods/test_direct_method.py
(its pixel, patch, Huber + reprojection, no-brightness and fallback configurations; every
``StepState`` field and the result's summary).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def direct_runs() -> dict[str, np.ndarray]:
    """``methods.direct.align`` on the room pair (tests/methods/test_direct_method.py's fixture)."""
    from nerfels.data.synth import antialiased_room_pair
    from nerfels.methods.direct import DirectConfig, Reprojection, align, patch_samples, pixel_samples
    from nerfels.solve.events import Recorder
    from nerfels.solve.joint import perturb_pose

    ref, query, T_gt = antialiased_room_pair(0, 1)
    T0 = perturb_pose(T_gt, 0.03, 2.0, 5)
    X = pixel_samples(ref, DirectConfig(direct_pixels=60, seed=4)).points
    p = X @ T_gt[:3, :3].T + T_gt[:3, 3]
    xy = (p @ ref.K.T)[:, :2] / p[:, 2:] + np.random.default_rng(2).normal(0, 1.0, size=(len(X), 2))
    out: dict[str, np.ndarray] = {}
    centres = np.stack(np.meshgrid(np.linspace(40, 280, 6), np.linspace(40, 200, 4)), -1).reshape(-1, 2)
    for name, cfg, patches, reproj in (
            ("pixels", DirectConfig(), False, False),
            ("huber-reproj", DirectConfig(robust="huber", reprojection=True, levels=3, direct_pixels=800), False, True),
            ("patches", DirectConfig(direct_patches=24, patch_size=8, levels=2), True, False),
            ("no-brightness", DirectConfig(affine_brightness=False, robust="none", direct_pixels=500, iters=5), False,
             False),
            ("fallback", DirectConfig(direct_pixels=300, min_samples=5000), False, False)):
        samples = patch_samples(ref, centres, cfg) if patches else pixel_samples(ref, cfg)
        rp = Reprojection(X, xy, ref.K.copy(), 1.0, reproj)
        rec = Recorder(wants={"patches"})
        res = align(ref, query.rgb, query.K, T0, samples, cfg, rp, [rec])
        key = f"direct/{name}"
        out[f"{key}/T"] = res.T_query_ref
        out[f"{key}/brightness"] = res.brightness
        out[f"{key}/summary"] = np.array([res.iterations, res.sigma, res.n_samples]
                                         + [res.loss_initial.get(t, np.nan) for t in ("photometric", "reprojection", "total")]
                                         + [res.loss_final.get(t, np.nan) for t in ("photometric", "reprojection", "total")])
        out[f"{key}/status"] = np.array([res.status, res.message])
        out[f"{key}/levels"] = np.array([[e["level"], e["iterations"], e["rejected"], e["sigma"]] for e in res.levels])
        out[f"{key}/levels_converged"] = np.array([e["converged"] for e in res.levels])
        steps = rec.steps("direct")
        out[f"{key}/events/count"] = np.array([len(rec.events), len(steps)])
        out[f"{key}/events/poses"] = np.stack([s.T_query_ref for s in steps])
        out[f"{key}/events/step"] = np.array([s.step for s in steps])
        out[f"{key}/events/losses"] = np.array([[s.losses[t] for t in ("photometric", "reprojection", "total")]
                                                for s in steps])
        out[f"{key}/events/costs"] = np.array([[s.costs["photometric"], s.costs["reprojection"]] for s in steps])
        out[f"{key}/events/damping"] = np.array([np.nan if s.damping is None else s.damping for s in steps])
        out[f"{key}/events/accepted"] = np.array([-1 if s.accepted is None else int(s.accepted) for s in steps])
        out[f"{key}/events/level"] = np.array([s.level for s in steps])
        out[f"{key}/events/brightness"] = np.stack([s.brightness for s in steps])
        out[f"{key}/events/patch_losses"] = np.stack([s.patch_losses for s in steps])
        out[f"{key}/events/patch_counts"] = np.stack([s.patch_counts for s in steps])
        for f in ("uv", "rendered", "observed", "residual", "mask"):
            out[f"{key}/events/patches/{f}"] = np.stack([getattr(s.patches, f) for s in steps])
    return out


def runs(only: str = "") -> dict[str, np.ndarray]:
    if only == "direct":
        return direct_runs()
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.geometry.se3 import se3_exp
    from nerfels.methods.inerf import InerfConfig, refine_inerf
    from nerfels.pose.confidence import ConfidenceConfig
    from nerfels.pose.pnp import PnPConfig, estimate_pnp
    from nerfels.solve.events import Recorder
    from nerfels.solve.inversion import InversionConfig, invert_nerfel
    from nerfels.solve.joint import JointConfig, refine_pose
    from nerfels.solve.patches import PlanarPatches, image_tensor
    from tests.methods.test_inerf_method import _room_pair, room_render
    from tests.solve.conftest import make_wall_pair
    from tests.solve.test_inversion import PlaneScene, _codes

    torch.set_num_threads(1)
    out: dict[str, np.ndarray] = {}
    pair = make_wall_pair()
    cam = PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)
    for seed in (0, 1):
        xy, X, xq, _ = pair.matches(12, 4.0, seed)
        # the wall's 12 matches fail the confidence test's ambiguity criterion (nerfels.pose.confidence,
        # after this script was written): the pose RANSAC returns, without that test
        pnp = estimate_pnp(X, xq, pair.query.K, cam.width, cam.height,
                           PnPConfig(ransac_px=12, accept=ConfidenceConfig(max_ambiguity=1e9)))
        model = PlanarPatches(image_tensor(pair.ref.rgb), xy[:6], X[:6, 2], cam, cam, 16)
        for name, cfg in {"adam": JointConfig(iters=60, lambda_photo=1e4),
                          "adam-huber": JointConfig(iters=40, robust="huber", returned="best"),
                          "adam-photo": JointConfig(iters=40, reprojection=False, lambda_photo=1e4),
                          "lm-noise": JointConfig.preset("noise", iters=20)}.items():
            rec = Recorder()
            res = refine_pose(pnp.T_query_ref, X, xq, cam, image_tensor(pair.query.rgb), model, cfg, [rec])
            key = f"joint/{name}/{seed}"
            out[f"{key}/T"] = res.T_query_ref
            for k, v in res.history.items():
                out[f"{key}/history/{k}"] = v
            out[f"{key}/events/poses"] = rec.poses("refine")
            out[f"{key}/events/lr"] = np.array([s.lr for s in rec.steps("refine")])
    plane = PlaneScene()
    for name, cfg, size in (("cpu", InversionConfig.preset("cpu"), 32),
                            ("all-pixels", InversionConfig(iters=8, ray_budget=None, prune_every=0, crop_size=16), 16)):
        rec = Recorder(wants={"codes"})
        res = invert_nerfel(plane.field, plane.crop(size), cfg, plane.render, up_cam=plane.up,
                            code0=_codes(cfg.n_hypotheses), observers=[rec])
        key = f"inversion/{name}"
        out[f"{key}/T"] = res.T_cam_nerfel.numpy()
        out[f"{key}/code"] = res.code.numpy()
        out[f"{key}/history"] = res.loss_history
        out[f"{key}/hypothesis_losses"] = res.hypothesis_losses
        out[f"{key}/events/poses"] = rec.poses("inversion")
        out[f"{key}/events/codes"] = np.stack([s.codes for s in rec.steps("inversion")])
    # the batched inversion (invert_nerfels: three Nerfels' hypotheses in one render a step)
    from nerfels.solve.inversion import invert_nerfels, reference_crop
    from tests.solve.test_inversion_batched import RADIUS, _cfg, setup

    bplane, bmodel = setup.__wrapped__()
    bcfg = _cfg()
    crops = [reference_crop(bplane.rgb, bplane.depth, bplane.camera, bplane.xy + np.array(o),
                            float(bplane.keypoint[2]), RADIUS, bcfg.crop_size)
             for o in ((0.0, 0.0), (6.0, -4.0), (-5.0, 3.0))]
    batched = invert_nerfels(bmodel.decoder, crops, [bcfg.replace(seed=3 + k) for k in range(3)],
                             bmodel.render_config, train_codes=bmodel.codes, background=bmodel.config.background,
                             up_cam=bplane.up)
    for i, res in enumerate(batched):
        out[f"inversion-batch/{i}/T"] = res.T_cam_nerfel.numpy()
        out[f"inversion-batch/{i}/code"] = res.code.numpy()
        out[f"inversion-batch/{i}/history"] = res.loss_history
        out[f"inversion-batch/{i}/hypothesis_losses"] = res.hypothesis_losses
    K, W, H, T_wr, T_gt, image = _room_pair()
    xi0 = torch.tensor([0.02, -0.015, 0.01, 0.04, -0.03, 0.05], dtype=torch.float64)
    T_init = (se3_exp(xi0) @ torch.as_tensor(T_gt)).numpy()
    interest = np.zeros((H, W), bool)
    interest[::7, ::5] = True
    for seed in (1, 2):
        rec = Recorder()
        res = refine_inerf(room_render, T_wr, T_init, K, image, interest,
                           InerfConfig.preset("cpu", iters=40, batch_rays=256), [rec], seed=seed)
        out[f"inerf/{seed}/T"] = res.T_query_ref
        out[f"inerf/{seed}/losses"] = res.losses
        out[f"inerf/{seed}/events/poses"] = rec.poses("inerf")
        out[f"inerf/{seed}/events/lr"] = np.array([s.lr for s in rec.steps("inerf")])
    out.update(direct_runs())
    return {k: v for k, v in out.items() if k.startswith(only)}


def main(argv: list[str]) -> int:
    if len(argv) not in (2, 3) or argv[0] not in ("save", "check"):
        print(__doc__)
        return 2
    mode, path, only = (*argv, "")[:3]
    got = runs(only)
    if mode == "save":
        np.savez(path, **got)
        print(f"saved {len(got)} arrays to {path}")
        return 0
    with np.load(path, allow_pickle=False) as before:
        names = sorted({k for k in before.files if k.startswith(only)} | set(got))
        bad = 0
        for k in names:
            if k not in before.files or k not in got:
                print(f"MISSING {k}")
                bad += 1
                continue
            numeric = before[k].dtype.kind in "fc"
            same = before[k].shape == got[k].shape and np.array_equal(before[k], got[k], equal_nan=numeric)
            bad += not same
            diff = "" if same else (f" max |diff| {np.nanmax(np.abs(before[k] - got[k]))}"
                                    if numeric and before[k].shape == got[k].shape else f" {got[k]!r}"[:200])
            print(f"{'same' if same else 'DIFFERENT'} {k} {before[k].shape}{diff}")
    print(f"{len(names) - bad} of {len(names)} arrays bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
