"""The ``nerfels`` method: PnP refined photometrically with Nerfels (paper, section 5).

Per pair, with a trained model (``context.model_path``, a ``model.pt`` from ``nerfels
train``):

1. ``features``, ``pnp``: exactly the ``pnp`` method (``PnPMethod.solve``); its pose is
   ``T_query_ref_init``.  A failed PnP is a failed pair.
2. ``select``: ``nerfels.solve.select_keypoints`` (8 x 6 grid, best 6 by detection
   score) over the PnP inliers with valid depth whose Nerfel sphere lies entirely in
   front of the reference camera (depth > ``r_s``: inversion needs the whole crop).
3. ``invert``: Eq. 2 per selected keypoint (``nerfels.solve.inversion.invert_nerfel``):
   its code and ``T_ref_nerfel`` in the reference camera frame.  The roll of the initial
   poses comes from the reference camera's up (``up_cam = R_cam_world[:, 1]``, the
   convention mining used for the canonical frames).  This uses the reference *pose*,
   which is fair in the paper's setting: the reference is a mapped frame whose pose and
   depth are known (its depth already lifts the PnP points); only the query is unknown.
   ``use_up=false`` spreads the roll over hypotheses instead.
4. ``bake``: each recovered Nerfel is evaluated once on a voxel grid
   (``nerfels.render.baked``; ``bake_resolution``, colour shaded for the reference view),
   so the 200 pose iterations do trilinear lookups instead of MLP evaluations;
   ``renderer=mlp`` renders with the decoder instead (the reference; no bake stage).
5. ``refine``: Eq. 3 (``nerfels.solve.refine_pose``) with ``NerfelPatches``: the
   Nerfels rendered at ``T_query_ref @ T_ref_nerfel`` into the query pixels their spheres
   cover at the PnP pose, masked by rendered alpha (M_R).

Options (``context.options``, strings from a command line are converted): everything
``nerfels.methods.refine`` takes (``preset``, ``lambda_photo``, ``iters``, ``lr``, ...,
``n_select``, ``grid``, and the ``pnp`` method's options; for the paper's ablations
``reprojection=false``, photometric term only, and ``init_perturb_m`` /
``init_perturb_deg``, a seeded move of the PnP pose that the Nerfels' query pixels and
the refinement then start from), plus

- ``renderer``: ``baked`` (default) or ``mlp``; ``bake_resolution`` (32);
- ``patch_size``: at most ``patch_size^2`` query pixels per Nerfel (16);
- ``render_coarse``, ``render_fine``: samples per ray and Nerfel in the refinement
  (default 24 and 0; -1: the model's own ``RenderConfig``);
- ``inversion_preset``: ``pair`` (default, sized for the 20 s per pair CPU target:
  4 hypotheses on the cone, 30 steps of 512 rays with 12 coarse samples, halving every
  10 steps; for a textured model, ``depth``: one hypothesis from the reference depth,
  then the texture), ``cpu``, ``depth`` or ``paper`` (``InversionConfig.preset``); ``inversion_iters``,
  ``inversion_hypotheses``, ``inversion_rays``, ``inversion_coarse``,
  ``inversion_fine``, ``inversion_crop_size`` (default: the model's mined crop size
  when its mined set's ``.json`` is readable, else 32) override it; ``use_up`` (true).

With ``MethodContext.inversion_memo`` (``nerfels.methods.memo.InversionMemo``) the
inversion and the bake are answered from the memo where a method built with it already
computed them for the same reference crops, config and model (a basin's starts, the
viewer's reruns): the reused Nerfels are bit-identical, their events are flagged
``reused``, and ``extras["inversion_reused"]`` / ``extras["bake_reused"]`` count them.

``extras``: the ``pnp`` extras plus ``n_selected``, ``selected``, ``iterations``,
``loss_initial``/``loss_final`` (each term), ``refine`` (the ``JointResult`` summary),
``inversion`` (per Nerfel: ``loss_final``, ``photometric_error``, ``alpha_error``,
``nearest_code``, ``nearest_cosine``, ``nearest_l2``, ``seconds``), ``renderer``,
``skipped`` (keypoints whose crop could not be cut) and the configs used.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.methods import register
from nerfels.methods.base import MethodContext, load_method_model
from nerfels.methods.pnp import PnPMethod
from nerfels.methods.refine import JointRefinement, refinement_stage, split_and_make_pnp
from nerfels.methods.stages import PnPBasedMethod

RENDERERS = ("baked", "mlp")

# The method's own inversion preset: overrides of InversionConfig's "cpu" preset sized
# for the 20 s per pair target.  Measured on one 640x480 synthetic pair (SIFT, the `cpu`
# 4 x 128 decoder trained ~6 min, 1 torch thread, a 2-core machine at load ~7): 2.4-2.6 s
# per Nerfel (the first pays ~2.5 s more: torch.optim.Adam's one-off import), 17.7 s for
# 6; bake 1.3 s; refine 10.3 s (200 iterations, 6 x 16^2 rays, 24 samples): 31 s a pair
# there, over the target on that load.  The `cpu` preset (16 hypotheses, 60 steps of 1536
# rays) took 13 s per Nerfel (80 s for 6) for a mean final inversion loss of 0.043
# against this preset's 0.055, the same final pose on that pair.
PAIR_INVERSION = dict(n_hypotheses=4, iters=30, ray_budget=512, n_coarse=12, n_fine=0, prune_every=10)

PATCH_DEFAULTS: dict[str, Any] = {
    "renderer": "baked", "bake_resolution": 32, "patch_size": 16, "render_coarse": 24, "render_fine": 0,
    "inversion_preset": "pair", "inversion_iters": -1, "inversion_hypotheses": -1, "inversion_rays": -1,
    "inversion_coarse": -1, "inversion_fine": -1, "inversion_crop_size": -1, "use_up": True,
}


def _mined_crop_size(model) -> int | None:
    """The crop size the model was trained on: stored in the model (``meta["crop_size"]``,
    every model `nerfels train` writes), else -- a model from before that -- from its mined
    set's ``.json`` when that file is found, else None."""
    stored = (model.meta or {}).get("crop_size")
    if stored is not None:
        return int(stored)
    if not model.mined_path:
        return None
    p = Path(model.mined_path)
    js = p.with_suffix(".json") if p.suffix in (".npz", ".json") else p.with_name(p.name + ".json")
    try:
        return int(json.loads(js.read_text())["crop_size"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def inversion_config(options: dict[str, Any], model) -> Any:
    """The ``InversionConfig`` of ``options`` (module docstring) for ``model``."""
    from nerfels.solve.inversion import InversionConfig

    name = str(options["inversion_preset"])
    if name == "pair":
        textured = getattr(model.config.decoder, "texture_res", 0) > 0
        cfg = InversionConfig.preset("depth") if textured else InversionConfig.preset("cpu", **PAIR_INVERSION)
    else:
        cfg = InversionConfig.preset(name)
    crop = _mined_crop_size(model)
    if crop is not None:
        cfg = cfg.replace(crop_size=crop)
    fields = {"inversion_iters": "iters", "inversion_hypotheses": "n_hypotheses", "inversion_rays": "ray_budget",
              "inversion_coarse": "n_coarse", "inversion_fine": "n_fine", "inversion_crop_size": "crop_size"}
    changes = {f: int(options[k]) for k, f in fields.items() if int(options[k]) >= 0}
    return cfg.replace(**changes) if changes else cfg


def load_nerfel_model(path: Path | None, method: str = "nerfels", device: str = "cpu"):
    """The ``NerfelModel`` of ``MethodContext.model_path`` for ``method``, its decoder
    evaluated on ``device`` (``MethodContext.device``; ``nerfels.train.model_on``: the
    codes and everything built from them stay on the CPU); ConfigError when there is no
    model, it cannot be read or this torch cannot use the device."""
    from nerfels.train import load_model

    return load_method_model(method, path, lambda p: load_model(p, device=device),
                             "a trained model: pass --model model.pt (MethodContext.model_path)")


class NerfelsMethod(PnPBasedMethod):
    """PnP -> selection -> Nerfel inversion -> bake -> joint PnP + Nerfel photometric refinement.

    Args:
        model: a ``NerfelModel`` (``nerfels.train.load_model``).
        pnp: the ``PnPMethod`` giving matches, inliers and the initial pose.
        refinement: the ``RefinementStage`` (``JointRefinement``); selection: ``SelectionConfig``.
        inversion: ``InversionConfig``.
        options: the Nerfel options (``PATCH_DEFAULTS`` keys, converted).
        memo: an ``InversionMemo`` (``MethodContext.inversion_memo``), or None.
    """

    name = "nerfels"

    def __init__(self, model, pnp: PnPMethod, refinement: JointRefinement, selection, inversion,
                 options: dict[str, Any], memo=None):
        from nerfels.render.baked import BakeConfig

        if options["renderer"] not in RENDERERS:
            raise ConfigError(f"nerfels option 'renderer': expected one of {', '.join(RENDERERS)}, "
                              f"got {options['renderer']!r}")
        self.model, self.pnp, self.refinement = model, pnp, refinement
        self.selection, self.inversion = selection, inversion
        self.options = dict(options)
        self.memo = memo
        self.bake_config = BakeConfig(resolution=int(options["bake_resolution"]), radius=float(model.radius))
        render = model.render_config
        if int(options["render_coarse"]) >= 0:
            render = render.replace(n_coarse=int(options["render_coarse"]))
        if int(options["render_fine"]) >= 0:
            render = render.replace(n_fine=int(options["render_fine"]))
        self.render = render.replace(density_noise_std=0.0)

    @property
    def joint(self):
        """The refinement stage's ``JointConfig``."""
        return self.refinement.joint

    def refine_pnp(self, st, ref: Frame, query: Frame, observers: Sequence[Any], seconds: dict,
                   extras: dict) -> np.ndarray:  # [4, 4]
        """Refined ``T_query_ref`` from the PnP stage's output ``st``
        (``PnPBasedMethod.estimate``); ``observers`` see ``inversion`` (one stage per
        Nerfel) and ``refine``."""
        import torch

        from nerfels.geometry.camera import PinholeCamera
        from nerfels.methods.evidence import emit_selection
        from nerfels.solve.inversion import invert_keypoints
        from nerfels.solve.selection import select_keypoints

        model, r = self.model, float(self.model.radius)

        # -- select: PnP inliers whose sphere is in front of the reference camera
        t0 = time.perf_counter()
        m = st.matches
        xy_ref = m.xy_ref
        depth = st.lifted.depth
        usable = self.selection.usable_of(st.inliers & np.isfinite(depth) & (depth > 1.05 * r))
        sel = select_keypoints(xy_ref, m.kp_ref.scores[m.idx_ref], usable, ref.width, ref.height, self.selection)
        emit_selection(observers, sel, usable, self.selection)
        cam_ref = PinholeCamera.from_K(ref.K, ref.width, ref.height)
        cam_query = PinholeCamera.from_K(query.K, query.width, query.height)
        t1 = time.perf_counter()

        # -- invert: one Nerfel per selected keypoint, in the reference camera frame
        up = None
        if self.options["use_up"] and ref.T_world_cam is not None and np.isfinite(ref.T_world_cam).all():
            up = torch.as_tensor(np.asarray(ref.T_world_cam, np.float64)[:3, :3].T[:, 1].copy())  # R_cam_world[:, 1]
        inv_cfg = self.inversion
        codes, poses, inv_report, kept, skipped = [], [], [], [], []
        inverted = invert_keypoints(model, ref.rgb, ref.depth, cam_ref, xy_ref[sel], depth[sel], inv_cfg, up_cam=up,
                                    observers=observers, skip_unusable=True,
                                    memo=None if self.memo is None else self.memo.bind(model))
        for k, res in zip(sel, inverted):
            if isinstance(res, ValueError):  # a crop without usable pixels: that keypoint carries no Nerfel
                skipped.append({"keypoint": xy_ref[k].tolist(), "reason": str(res)})
                continue
            kept.append(int(k))
            codes.append(res.latent)  # the code, with its texture for a textured decoder
            poses.append(res.T_cam_nerfel)
            inv_report.append({k2: res.summary()[k2] for k2 in (
                "loss_final", "photometric_error", "alpha_error", "nearest_code", "nearest_cosine", "nearest_l2",
                "hypothesis", "seconds")})
        t2 = time.perf_counter()

        res, baked_seconds, refine_seconds = self.bake_and_refine(st, query, cam_query, codes, poses, observers,
                                                                  extras)
        seconds.update(select=t1 - t0, invert=t2 - t1, bake=baked_seconds, refine=refine_seconds)
        kept_idx = np.asarray(kept, np.int64)
        extras.update(
            inversion_reused=int(sum(not isinstance(r, ValueError) and r.reused for r in inverted)),
            n_selected=int(len(kept_idx)),
            selected=xy_ref[kept_idx],
            skipped=skipped,
            iterations=res.iterations,
            loss_initial=res.loss_initial,
            loss_final=res.loss_final,
            refine=res.summary(),
            inversion=inv_report,
            renderer=self.options["renderer"],
            joint_config=self.joint.to_dict(),
            selection_config={"n_select": self.selection.n_select, "grid": list(self.selection.grid)},
            inversion_config=inv_cfg.to_dict(),
            render_config=dataclasses.asdict(self.render),
            patch_options=self.options,
            up_known=up is not None,
        )
        return res.T_query_ref

    def bake_and_refine(self, st, query: Frame, cam_query, codes: list, poses: list, observers: Sequence[Any] = (),
                        extras: dict | None = None):
        """Bake the Nerfels (``codes``: ``[d_c]`` tensors, ``poses``: their ``T_ref_nerfel
        [4, 4]``) unless ``renderer=mlp`` (from ``self.memo`` when it holds that bake:
        ``extras["bake_reused"]``), and run the refinement stage (Eq. 3) from the PnP
        stage ``st``'s pose (reprojection only when there are no Nerfels).  Returns
        ``(JointResult, bake seconds, refine seconds)``."""
        import torch

        from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels

        model = self.model
        t2 = time.perf_counter()
        patch_model, baked_seconds = None, 0.0
        if codes:
            C, T_rn = torch.stack(codes), torch.stack(poses)
            baked = None
            if self.options["renderer"] == "baked":
                if self.memo is None:
                    baked = bake_nerfels(model.decoder, C, T_rn, self.bake_config)
                else:
                    from nerfels.methods.memo import bake_key

                    key = bake_key(self.memo.digest(model), C, T_rn, self.bake_config)
                    baked, reused = self.memo.bake(key, lambda: bake_nerfels(model.decoder, C, T_rn,
                                                                             self.bake_config))
                    if extras is not None:
                        extras["bake_reused"] = bool(reused)
                baked_seconds = time.perf_counter() - t2  # the MLP renderer bakes nothing: 0
            patch_model = NerfelPatches(model.decoder, C, T_rn, st.pnp.T_query_ref, cam_query, self.render,
                                        baked=baked, patch_size=int(self.options["patch_size"]),
                                        background=float(model.config.background))
        t3 = time.perf_counter()
        res = self.refinement.refine(st, query, patch_model, observers)
        return res, baked_seconds, time.perf_counter() - t3


@register("nerfels")
def make_nerfels(context: MethodContext) -> NerfelsMethod:
    """Factory for ``get_method("nerfels", context)`` (module docstring for the options)."""
    joint, selection, options, pnp = split_and_make_pnp("nerfels", context, PATCH_DEFAULTS)
    model = load_nerfel_model(context.model_path, device=context.device)
    return NerfelsMethod(model, pnp, refinement_stage(joint, context), selection, inversion_config(options, model),
                         options, memo=context.inversion_memo)


__all__ = ["NerfelsMethod", "make_nerfels", "inversion_config", "load_nerfel_model", "PATCH_DEFAULTS", "PAIR_INVERSION", "RENDERERS"]
