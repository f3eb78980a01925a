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
   cover at the PnP pose, masked by rendered alpha (M_R); with ``regrid=K`` the pixels are
   chosen again where each solve ends and the solve run again (``nerfels.solve.regrid``;
   the bake, shaded for its view, is kept).

Options (``context.options``, strings from a command line are converted): everything
``nerfels.methods.refine`` takes (``preset``, ``lambda_photo``, ``iters``, ``lr``, ...,
``n_select``, ``grid``, and the ``pnp`` method's options; for the paper's ablations
``reprojection=false``, photometric term only, and ``init_perturb_m`` /
``init_perturb_deg``, a seeded move of the PnP pose that the Nerfels' query pixels and
the refinement then start from; ``regrid``, ``regrid_tol_deg``, ``regrid_tol_m``), plus

- ``renderer``: ``baked`` (default) or ``mlp``; ``bake_resolution`` (32); the hybrids of
  docs/results.md §3.42: ``baked-density`` (the grid's density, the MLP's colour) and
  ``baked-colour`` (the MLP's density, the grid's colour);
- ``mlp_view``: the MLP colour (``mlp``, ``baked-density``) shaded along each query ray
  (``query``, default) or along one direction per Nerfel (``fixed``: the bake's);
- ``bake_colour``: ``fixed`` (default) or ``per_voxel`` (``BakeConfig.colour``);
- ``bake_density``: ``activated`` (default: the grid interpolates the density) or ``raw``
  (it interpolates the pre-activation density, then ``softplus``; ``BakeConfig.density``,
  docs/results.md §3.51);
- ``view_from``: the camera the bake's colour and ``mlp_view=fixed`` are shaded for:
  ``reference`` (default) or ``start`` (the query camera at the refinement's start pose,
  baked once per pair there; not memoised across starts);
- ``pe_anneal``: coarse-to-fine positional encoding (BARF, Lin et al. ICCV 2021;
  docs/results.md §3.45), ``""`` (default: off) or increasing window positions
  ``"a1,a2,..."`` with ``0 <= a_i < L_x`` (the decoder's ``n_freqs_xyz``, 10): before the
  refinement against the trained field, one refinement per ``a_i`` against the MLP with
  its point encoding windowed at ``alpha = a_i`` (band ``k`` weighted by ``(1 - cos(pi
  clamp(alpha - k, 0, 1))) / 2``, ``nerfels.render.encoding``), each started where the
  last ended, the first at the start pose; the last refinement, at ``alpha = L_x`` (the
  trained field, unchanged), starts where ``a_n``'s ended.  Each is the refinement the
  other options ask for (LM to convergence or ``iters``), with its noise scales
  re-estimated at its start.  Only the MLP's parts are windowed: under
  ``renderer=baked-colour`` the MLP density, the grid's colour staying the trained
  field's bake (a grid is sampled from the field once; a windowed bake per stage is not
  built); ``renderer=baked`` refuses the option.  ``extras["warm_starts"]`` gives each
  stage's alpha, iterations, losses, stop reason (``converged``), rejected steps and end
  pose (``T_query_ref``); ``iterations`` counts every stage's;
- ``geometry`` / ``appearance`` (docs/results.md §3.71;
  ``nerfels.solve.nerfel_patches.ReferenceColourPatches``, ``nerfels.solve.splat.depth_patches``):
  where the rendered surface and its colour come from.  ``geometry``: ``field`` (default: the
  Nerfels' density) or ``depth`` (the reference depth's points within ``r_s`` of each
  Nerfel's centre, splatted as the ``simulated`` oracle splats them, on the Nerfels' query
  pixels); ``appearance``: ``field`` (default: the Nerfels' colour; under ``geometry=depth``
  each point takes its Nerfel's own render in the reference camera) or ``reference`` (the
  reference image at each sample's reference projection; under ``geometry=depth`` the
  oracle on the Nerfels' centres and pixels).  Diagnostics: only the defaults are the method;
- ``patch_size``: at most ``patch_size^2`` query pixels per Nerfel (16);
- ``render_coarse``, ``render_fine``: samples per ray and Nerfel in the refinement
  (default 24 and 0; -1: the model's own ``RenderConfig``);
- ``inversion_preset``: ``pair`` (default, sized for the 20 s per pair CPU target:
  4 hypotheses on the cone, 30 steps of 512 rays with 12 coarse samples, halving every
  10 steps; for a textured model, ``depth-lean``: one hypothesis from the reference
  depth, 4 steps of 256 rays, then the texture fitted on the final evaluation's
  samples; docs/results.md §3.21 measures ``depth-fast`` (the same with a render per
  texture step) against ``depth``, §3.25 ``depth-lean`` against ``depth-fast``),
  ``cpu``, ``depth`` (the same in 60 steps of 1536 rays), ``depth-fast``,
  ``depth-lean`` or ``paper``
  (``InversionConfig.preset``); ``inversion_iters``,
  ``inversion_hypotheses``, ``inversion_rays``, ``inversion_coarse``,
  ``inversion_fine``, ``inversion_crop_size`` (default: the model's mined crop size
  when its mined set's ``.json`` is readable, else 32), ``inversion_step_coarse``
  (samples per ray of the optimisation steps only, ``InversionConfig.step_coarse``),
  ``inversion_texture_res``, ``inversion_texture_iters`` (a textured model's test-time
  texture side and its Adam steps, ``InversionConfig.texture_res`` / ``texture_iters``),
  ``inversion_depth_weight`` (the depth term's weight, ``depth_weight``: 0.5 in the
  ``depth*`` presets), ``inversion_depth_spread`` (the spread term's, ``depth_spread_weight``:
  ``sum_i w_i |t_i - z*|`` per inside ray, 0 in every preset), ``inversion_lr_code`` (the
  code's Adam rate, ``lr_code``; each of the three a number >= 0, negative: the preset's) and
  ``inversion_code_init`` (``random`` or ``mean``, ``code_init``; empty: the preset's)
  override it (docs/results.md §3.81); ``use_up`` (true);
- ``inversion_views``: ``K``, the views each Nerfel is fitted to (1, default: the reference
  crop alone, as before, bit for bit); ``K > 1``: the reference plus up to ``K - 1`` other
  frames of ``inversion_views_dataset`` (a path: the sequence being evaluated) that see
  the Nerfel's centre, with their file poses and depth, never the query nor a frame within
  ``inversion_views_exclude`` (4) sequence positions of it, within
  ``inversion_views_max_deg`` (30) of the reference's view and passing the visibility test
  at ``inversion_views_depth_tol`` (0.1 m; ``choose_views``); the loss summed over
  the views (``nerfels.solve.inversion.stack_views``), ``extras["inversion_views"]`` the
  frames of each Nerfel (docs/results.md §3.83).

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
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from nerfels._config import Config, check_fields
from nerfels.data.frame import Frame
from nerfels.errors import ConfigError, did_you_mean
from nerfels.methods.base import MethodContext, load_method_model
from nerfels.methods.refine import PatchSource, PatchStage, register_patch_method

# renderer -> (density, colour), each from the baked grid or the MLP
RENDERER_PARTS = {"baked": ("baked", "baked"), "mlp": ("mlp", "mlp"), "baked-density": ("baked", "mlp"),
                  "baked-colour": ("mlp", "baked")}
RENDERERS = tuple(RENDERER_PARTS)
MLP_VIEWS = ("query", "fixed")
VIEWS_FROM = ("reference", "start")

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
    "mlp_view": "query", "bake_colour": "fixed", "bake_density": "activated", "view_from": "reference",
    "pe_anneal": "", "geometry": "field", "appearance": "field",
    "inversion_preset": "pair", "inversion_iters": -1, "inversion_hypotheses": -1, "inversion_rays": -1,
    "inversion_coarse": -1, "inversion_fine": -1, "inversion_crop_size": -1, "inversion_step_coarse": -1,
    "inversion_texture_res": -1, "inversion_texture_iters": -1, "inversion_depth_weight": -1.0,
    "inversion_depth_spread": -1.0, "inversion_lr_code": -1.0, "inversion_code_init": "", "use_up": True,
    # several views per Nerfel (ViewSource below, docs/results.md §3.83); 1: the reference crop alone
    "inversion_views": 1, "inversion_views_dataset": "", "inversion_views_exclude": 4,
    "inversion_views_max_deg": 30.0, "inversion_views_depth_tol": 0.1,
}
# the options of nerfels.methods.nerfels.ViewConfig's fields
VIEW_OPTIONS = {"inversion_views": "views", "inversion_views_exclude": "exclude", "inversion_views_max_deg": "max_deg",
                "inversion_views_depth_tol": "depth_tol"}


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
        cfg = InversionConfig.preset("depth-lean") if textured else InversionConfig.preset("cpu", **PAIR_INVERSION)
    else:
        cfg = InversionConfig.preset(name)
    crop = _mined_crop_size(model)
    if crop is not None:
        cfg = cfg.replace(crop_size=crop)
    fields = {"inversion_iters": "iters", "inversion_hypotheses": "n_hypotheses", "inversion_rays": "ray_budget",
              "inversion_coarse": "n_coarse", "inversion_fine": "n_fine", "inversion_crop_size": "crop_size",
              "inversion_step_coarse": "step_coarse", "inversion_texture_res": "texture_res",
              "inversion_texture_iters": "texture_iters"}
    changes: dict[str, Any] = {f: int(options[k]) for k, f in fields.items() if int(options[k]) >= 0}
    # the loss and the code's rate (docs/results.md §3.81): a negative number keeps the preset's
    floats = {"inversion_depth_weight": "depth_weight", "inversion_depth_spread": "depth_spread_weight",
              "inversion_lr_code": "lr_code"}
    changes.update({f: v for k, f in floats.items() if (v := float(options[k])) >= 0})
    if str(options["inversion_code_init"]):
        changes["code_init"] = str(options["inversion_code_init"])
    return cfg.replace(**changes) if changes else cfg


def load_nerfel_model(path: Path | None, method: str = "nerfels", device: str = "cpu"):
    """The ``NerfelModel`` of ``MethodContext.model_path`` for ``method``, its decoder
    evaluated on ``device`` (``MethodContext.device``; ``nerfels.train.model_on``: the
    codes and everything built from them stay on the CPU); ConfigError when there is no
    model, it cannot be read or this torch cannot use the device."""
    from nerfels.train import load_model

    return load_method_model(method, path, lambda p: load_model(p, device=device),
                             "a trained model: pass --model model.pt (MethodContext.model_path)")


@register_patch_method("nerfels")
class NerfelSource(PatchSource):
    """Nerfels recovered per pair: the selected keypoints (in front of the reference by
    more than the sphere radius) inverted (Eq. 2, stage ``inversion`` per Nerfel),
    baked, and rendered in the query (``NerfelPatches``).

    Attributes:
        model: the ``NerfelModel`` (``MethodContext.model_path``).
        inversion: the ``InversionConfig``; memo: an ``InversionMemo`` or None.
        render: the refinement's ``RenderConfig``; bake_config: the ``BakeConfig``.
    """

    defaults = PATCH_DEFAULTS
    blurred_levels = False  # the Nerfels are rendered, not cut from the reference image
    model_method = "nerfels"  # the method named in a model-loading error

    def __init__(self, options: dict[str, Any], context: MethodContext, model=None):
        from nerfels.render.baked import COLOUR_MODES, DENSITY_MODES, BakeConfig
        from nerfels.solve.nerfel_patches import APPEARANCES, GEOMETRIES

        if options["renderer"] not in RENDERERS:
            raise ConfigError(f"{self.model_method} option 'renderer': expected one of {', '.join(RENDERERS)}, "
                              f"got {options['renderer']!r}{did_you_mean(options['renderer'], RENDERERS)}")
        for key, allowed in (("mlp_view", MLP_VIEWS), ("view_from", VIEWS_FROM), ("bake_colour", COLOUR_MODES),
                             ("bake_density", DENSITY_MODES), ("geometry", GEOMETRIES), ("appearance", APPEARANCES)):
            if str(options.get(key, PATCH_DEFAULTS[key])) not in allowed:
                raise ConfigError(f"{self.model_method} option {key!r}: expected one of {', '.join(allowed)}, "
                                  f"got {options[key]!r}{did_you_mean(options[key], allowed)}")
        # a bake option under a renderer that takes that part from the MLP changed nothing, silently
        for key, part, what in (("bake_density", 0, "density"), ("bake_colour", 1, "colour")):
            value = str(options.get(key, PATCH_DEFAULTS[key]))
            if value != PATCH_DEFAULTS[key] and RENDERER_PARTS[options["renderer"]][part] != "baked":
                raise ConfigError(f"{self.model_method} option '{key}={value}' shapes the baked grid's {what}, which "
                                  f"renderer={options['renderer']} does not use (its {what} is the MLP's); use "
                                  f"renderer=baked or baked-{what}")
        super().__init__(options, context)
        self.model = model if model is not None else load_nerfel_model(context.model_path, self.model_method,
                                                                       context.device)
        self.memo = context.inversion_memo
        self.inversion = inversion_config(self.options, self.model) if "inversion_preset" in self.options else None
        self.bake_config = BakeConfig(resolution=int(options["bake_resolution"]), radius=float(self.model.radius),
                                      colour=str(options.get("bake_colour", PATCH_DEFAULTS["bake_colour"])),
                                      density=str(options.get("bake_density", PATCH_DEFAULTS["bake_density"])))
        render = self.model.render_config
        if int(options["render_coarse"]) >= 0:
            render = render.replace(n_coarse=int(options["render_coarse"]))
        if int(options["render_fine"]) >= 0:
            render = render.replace(n_fine=int(options["render_fine"]))
        self.render = render.replace(density_noise_std=0.0)
        self.pe_alphas = self._pe_alphas(options)
        self.views = None  # the other frames of each Nerfel (inversion_views > 1)
        if "inversion_views" in self.options:
            try:
                vcfg = ViewConfig(**{f: self.options[k] for k, f in VIEW_OPTIONS.items()})
            except (ValueError, TypeError) as exc:
                raise ConfigError(f"{self.model_method} option inversion_views*: {exc}") from None
            if vcfg.views > 1:
                self.views = ViewSource(str(self.options["inversion_views_dataset"]), vcfg)

    def _pe_alphas(self, options: dict[str, Any]) -> tuple[float, ...]:
        """The ``pe_anneal`` option's window positions (module docstring); ConfigError naming it."""
        import math

        text = str(options.get("pe_anneal", "")).strip()
        if not text:
            return ()
        L = int(self.model.config.decoder.n_freqs_xyz)
        where = f"{self.model_method} option 'pe_anneal'"
        try:
            alphas = tuple(float(a) for a in text.replace(" ", ",").split(",") if a)
        except ValueError:
            raise ConfigError(f"{where}: expected comma-separated numbers, got {text!r}") from None
        if not alphas or any(not math.isfinite(a) or not 0 <= a < L for a in alphas):
            raise ConfigError(f"{where}: each window position must be in [0, {L}) (the decoder's n_freqs_xyz), "
                              f"got {text!r}")
        if any(b <= a for a, b in zip(alphas, alphas[1:])):
            raise ConfigError(f"{where}: window positions must increase, got {text!r}")
        if (str(options.get("geometry", "field")), str(options.get("appearance", "field"))) != ("field", "field"):
            raise ConfigError(f"{where} windows the Nerfels' own render; it does not take geometry= / appearance=")
        if RENDERER_PARTS[options["renderer"]] == ("baked", "baked"):
            raise ConfigError(f"{where} windows the MLP: it needs renderer=mlp, baked-colour or baked-density, "
                              f"got renderer={options['renderer']}")
        return alphas

    def warm_starts(self, model) -> list[tuple[dict[str, Any], Any]]:
        """One refinement per ``pe_anneal`` position, coarse to fine (module docstring)."""
        return [({"pe_alpha": a}, model.windowed(a)) for a in self.pe_alphas]

    def centre_min_depth(self) -> float:
        """Coverage centres deeper than the Nerfel sphere (inversion needs the whole crop)."""
        return 1.05 * float(self.model.radius)

    def usable(self, st, ref: Frame) -> np.ndarray:  # [M] bool
        """PnP inliers whose Nerfel sphere lies in front of the reference camera (inversion
        needs the whole crop)."""
        depth = st.lifted.depth
        return st.inliers & np.isfinite(depth) & (depth > 1.05 * float(self.model.radius))

    def build(self, ref: Frame, query: Frame, chosen, stage: PatchStage | None = None):
        """Invert one Nerfel per selected keypoint in the reference camera frame (stage
        ``invert``; observers see ``inversion``), then ``nerfel_patches``."""
        import torch

        from nerfels.methods.stages import PairFailed
        from nerfels.solve.events import Emitter
        from nerfels.solve.inversion import InversionError, invert_keypoints

        stage = stage or PatchStage.quiet()
        up = None
        if self.options["use_up"] and ref.T_world_cam is not None and np.isfinite(ref.T_world_cam).all():
            up = torch.as_tensor(np.asarray(ref.T_world_cam, np.float64)[:3, :3].T[:, 1].copy())  # R_cam_world[:, 1]
        codes, poses, inv_report, kept, skipped = [], [], [], [], []
        views = None if self.views is None else self.views.bind(ref, query, chosen.camera_ref, self.inversion.crop_size,
                                                                 float(self.model.radius), self.inversion.antialias)
        with stage.timed("invert"):
            def invert():
                return invert_keypoints(self.model, ref.rgb, ref.depth, chosen.camera_ref, chosen.xy_ref,
                                        chosen.depth_ref, self.inversion, up_cam=up, observers=stage.observers,
                                        skip_unusable=True,
                                        memo=None if self.memo is None else self.memo.bind(self.model), views=views)

            try:
                # the list's key knows only the reference: with other views, Nerfel by Nerfel (each key names its views)
                if self.memo is not None and views is None and not Emitter(stage.observers).active:
                    # a re-run of this reference and these keypoints: the list at once, not crop by crop
                    # (with observers, invert_keypoints streams each reused Nerfel's events)
                    from nerfels.methods.memo import keypoints_key

                    key = keypoints_key(self.memo.digest(self.model), ref.rgb, ref.depth, chosen.camera_ref,
                                        chosen.xy_ref, chosen.depth_ref, self.inversion, up)
                    inverted, _ = self.memo.keypoints(key, invert)
                else:
                    inverted = invert()
            except InversionError as exc:  # never a NaN Nerfel handed to the bake and the refinement
                raise PairFailed(str(exc)) from None
            for j, res in enumerate(inverted):
                if isinstance(res, ValueError):  # a crop without usable pixels: that keypoint carries no Nerfel
                    skipped.append({"keypoint": chosen.xy_ref[j].tolist(), "reason": str(res)})
                    continue
                kept.append(j)
                codes.append(res.latent)  # the code, with its texture for a textured decoder
                poses.append(res.T_cam_nerfel)
                inv_report.append({k2: res.summary()[k2] for k2 in (
                    "loss_final", "photometric_error", "alpha_error", "nearest_code", "nearest_cosine", "nearest_l2",
                    "hypothesis", "seconds")})
        kept_idx = np.asarray(kept, np.int64)
        stage.extras.update(
            inversion_reused=int(sum(not isinstance(r, ValueError) and r.reused for r in inverted)),
            n_selected=int(len(kept_idx)), selected=chosen.xy_ref[kept_idx], skipped=skipped, inversion=inv_report,
            up_known=up is not None)
        if views is not None:  # the frames each kept Nerfel was fitted to, the reference first
            stage.extras["inversion_views"] = [views.used.get(int(j), [ref.name]) for j in kept_idx]
        patches = self.nerfel_patches(stage.st, chosen.camera_query, codes, poses, stage)
        geometry, appearance = str(self.options.get("geometry", "field")), str(self.options.get("appearance", "field"))
        if patches is None or (geometry, appearance) == ("field", "field"):
            return patches
        from nerfels.errors import DatasetError
        from nerfels.solve.nerfel_patches import ReferenceColourPatches
        from nerfels.solve.patches import image_tensor
        from nerfels.solve.splat import depth_patches

        if geometry == "field":  # the Nerfels' density, the reference's colour
            return ReferenceColourPatches(patches, image_tensor(ref.rgb), chosen.camera_ref)
        if ref.depth is None or ref.depth.shape != ref.rgb.shape[:2]:
            raise DatasetError(ref.name, f"nerfels option geometry=depth needs the reference frame's depth at the "
                                         f"colour resolution {ref.rgb.shape[:2]}")
        return depth_patches(patches, image_tensor(ref.rgb), ref.depth, chosen.camera_ref, appearance)

    def nerfel_patches(self, st, cam_query, codes: list, poses: list, stage: PatchStage):
        """``NerfelPatches`` of the Nerfels (``codes``: ``[d_c]`` tensors, ``poses``: their
        ``T_ref_nerfel [4, 4]``) at the PnP stage ``st``'s pose, baked (stage ``bake``)
        unless ``renderer=mlp`` (from ``self.memo`` when it holds that bake:
        ``extras["bake_reused"]``); None when there are no Nerfels (reprojection only)."""
        import torch

        from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels, view_directions

        model = self.model
        stage.seconds.setdefault("bake", 0.0)  # the MLP renderer bakes nothing: 0 s
        if not codes:
            return None
        C, T_rn = torch.stack(codes), torch.stack(poses)
        density, colour = RENDERER_PARTS[self.options["renderer"]]
        # the camera the colour is shaded for: the reference's, or the query's at the start pose
        opt = self.options.get
        T_view = T_rn
        if opt("view_from", "reference") == "start":
            T_view = torch.as_tensor(np.asarray(st.pnp.T_query_ref, np.float64)) @ T_rn.to(torch.float64)
        baked = None
        if "baked" in (density, colour):
            with stage.timed("bake"):
                if self.memo is None:
                    baked = bake_nerfels(model.decoder, C, T_view, self.bake_config)
                else:
                    from nerfels.methods.memo import bake_key

                    # the bake reads T_view only for its view origin: the key is the view's
                    key = bake_key(self.memo.digest(model), C, T_view, self.bake_config)
                    baked, reused = self.memo.bake(key, lambda: bake_nerfels(model.decoder, C, T_view,
                                                                             self.bake_config))
                    stage.extras["bake_reused"] = bool(reused)
        view_dirs = None
        if colour == "mlp" and opt("mlp_view", "query") == "fixed":
            view_dirs = view_directions(T_view).to(C.dtype)
        return NerfelPatches(model.decoder, C, T_rn, st.pnp.T_query_ref, cam_query, self.render, baked=baked,
                             patch_size=int(self.options["patch_size"]), background=float(model.config.background),
                             density=density, colour=colour, view_dirs=view_dirs)

    def report(self) -> dict[str, Any]:
        out = {"renderer": self.options["renderer"], "render_config": dataclasses.asdict(self.render)}
        for key in ("mlp_view", "bake_colour", "bake_density", "view_from", "pe_anneal", "geometry", "appearance"):
            if key in self.options and self.options[key] != PATCH_DEFAULTS[key]:
                out[key] = self.options[key]
        if self.inversion is not None:
            out["inversion_config"] = self.inversion.to_dict()
        if self.views is not None:
            out["inversion_views_config"] = self.views.config.to_dict()
        return out


# ------------------------------------------------------------------ where a Nerfel is seen
# The visibility test of a sphere in a frame (``nerfels-known``'s, reused for the other views below).

VISIBLE_SHARE = 0.5  # nerfels-known's visible_share
FOOTPRINT_GRID = 7  # footprint_points: a 7 x 7 grid over the square around the disc, 29 points in it


@dataclass(frozen=True, eq=False)
class VisibleNerfels:
    """Training Nerfels visible in a reference frame (``nerfels.methods.known``, step 2).

    Attributes:
        index: ``[K]`` int64 indices into the model's Nerfels (codes, frames).
        xy_ref: ``[K, 2]`` their centres' reference pixels.
        depth: ``[K]`` their centres' z in the reference camera (metres).
        T_ref_nerfel: ``[K, 4, 4]`` float64 canonical frames in the reference camera.
    """

    index: np.ndarray  # [K]
    xy_ref: np.ndarray  # [K, 2]
    depth: np.ndarray  # [K]
    T_ref_nerfel: np.ndarray  # [K, 4, 4]

    def subset(self, keep: np.ndarray) -> "VisibleNerfels":
        """The rows ``keep`` (bool ``[K]`` or indices)."""
        return VisibleNerfels(self.index[keep], self.xy_ref[keep], self.depth[keep], self.T_ref_nerfel[keep])


def footprint_points(centres: np.ndarray,  # [N, 3] sphere centres in the camera frame, z > 0
                     radius: float, grid: int = FOOTPRINT_GRID) -> np.ndarray:
    """``[N, S, 3]`` points of each sphere's cross-section facing the camera: the disc of
    ``radius`` through the centre, perpendicular to the ray to it, sampled by the points of
    a ``grid x grid`` grid over its bounding square that lie in it (``S = 29`` for 7).
    Every point is inside the sphere, so its pixel's ray meets the sphere: the pixels are
    the patch's footprint in that camera."""
    c = np.asarray(centres, np.float64).reshape(-1, 3)
    view = c / np.linalg.norm(c, axis=1, keepdims=True)  # [N, 3]
    e1 = np.cross(np.array([0.0, 1.0, 0.0]), view)  # (v_z, 0, -v_x): non-zero for v_z > 0
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(view, e1)
    s = np.linspace(-1.0, 1.0, grid)
    ss, tt = np.meshgrid(s, s, indexing="ij")
    disc = (ss * ss + tt * tt) <= 1.0 + 1e-12
    ss, tt = ss[disc], tt[disc]  # [S]
    return c[:, None, :] + radius * (ss[None, :, None] * e1[:, None, :] + tt[None, :, None] * e2[:, None, :])


def _pixels_in_image(P: np.ndarray,  # [..., 3] in the camera, z > 0 where it matters
                     K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """``(uv [..., 2], inside [...])``: the pinhole pixels of camera points ``P`` and whether
    each one's nearest pixel is in a ``width`` x ``height`` image (``-0.5 <= u < W - 0.5``)."""
    uv = P[..., :2] / P[..., 2:3] * np.diag(K)[:2] + K[:2, 2]
    inside = (uv[..., 0] >= -0.5) & (uv[..., 0] < width - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < height - 0.5)
    return uv, inside


def _depth_at_nearest(uv: np.ndarray, depth: np.ndarray) -> np.ndarray:  # [..., 2], [H, W] -> [...]
    """The depth map's value (float64) at each ``uv``'s nearest pixel, clipped into the image
    (read it only where ``_pixels_in_image`` says inside)."""
    H, W = depth.shape
    ui = np.clip(np.round(uv[..., 0]), 0, W - 1).astype(np.int64)
    vi = np.clip(np.round(uv[..., 1]), 0, H - 1).astype(np.int64)
    return depth[vi, ui].astype(np.float64)


def footprint_share(centres: np.ndarray,  # [N, 3] in the reference camera, z > radius
                    K: np.ndarray, depth_ref: np.ndarray,  # [3, 3], [H, W] metres, 0 = invalid
                    radius: float, depth_tol: float) -> np.ndarray:
    """``[N]`` the share of each footprint's samples (``footprint_points``, at their nearest
    pixels inside the image with valid depth) whose surface is not in front of the sphere:
    depth ``>= z - radius - depth_tol`` (no point of the sphere is nearer than ``z - radius``).
    1 where no sample has a valid depth (the centre's own test decides)."""
    H, W = depth_ref.shape
    uv, inside = _pixels_in_image(footprint_points(centres, radius), K, W, H)  # [N, S, 2], [N, S]
    d = _depth_at_nearest(uv, depth_ref)  # [N, S]
    known = inside & (d > 0)
    seen = known & (d >= np.asarray(centres, np.float64)[:, 2:3] - radius - depth_tol)
    n = known.sum(1)
    return np.where(n > 0, seen.sum(1) / np.maximum(n, 1), 1.0)


def visible_nerfels(T_world_nerfel: np.ndarray,  # [N, 4, 4]
                    T_world_ref: np.ndarray,  # [4, 4]
                    K: np.ndarray,  # [3, 3] reference intrinsics
                    depth_ref: np.ndarray,  # [H, W] metres, 0 = invalid
                    radius: float, depth_tol: float, share: float = VISIBLE_SHARE) -> VisibleNerfels:
    """The Nerfels whose centre is in front (``z > 1.05 radius``), inside the reference
    image and within ``depth_tol`` of the reference depth at its nearest pixel, and at
    least ``share`` of whose footprint is not behind a nearer surface (``footprint_share``;
    ``share=0``: the centre alone, the test before session 10)."""
    from nerfels.geometry.numpy_ops import invert_pose

    T_wn = np.asarray(T_world_nerfel, np.float64)
    depth_ref = np.asarray(depth_ref)
    if T_wn.ndim != 3 or T_wn.shape[1:] != (4, 4) or depth_ref.ndim != 2:
        raise ValueError(f"visible_nerfels: need T_world_nerfel [N, 4, 4] and depth_ref [H, W], got "
                         f"{T_wn.shape} and {depth_ref.shape}")
    H, W = depth_ref.shape
    T_rn = invert_pose(np.asarray(T_world_ref, np.float64)) @ T_wn  # [N, 4, 4]
    c = T_rn[:, :3, 3]  # [N, 3] centres in the reference camera
    z = c[:, 2]
    front = z > 1.05 * radius
    zs = np.where(front, z, 1.0)  # no division by ~0 behind the camera
    uv, inside = _pixels_in_image(np.column_stack([c[:, :2], zs]), K, W, H)  # [N, 2], [N]
    inside &= front
    d = _depth_at_nearest(uv, depth_ref)  # [N] the surface seen at the centre's pixel
    keep = inside & (d > 0) & (np.abs(d - z) <= depth_tol)
    if share > 0 and keep.any():
        keep[keep] = footprint_share(c[keep], K, depth_ref, radius, depth_tol) >= share
    idx = np.flatnonzero(keep)
    return VisibleNerfels(idx.astype(np.int64), uv[idx], z[idx], T_rn[idx])


# ------------------------------------------------------------------ a Nerfel's other views
# Other frames of a Nerfel's sphere, for an inversion fitted to several views (docs/results.md §3.83).
#
# The ``nerfels`` method inverts each selected Nerfel from its reference crop alone.  With the
# option ``inversion_views=K`` (K > 1) each Nerfel is fitted to its crop in the reference
# *and* in up to ``K - 1`` other frames of the dataset (``inversion_views_dataset``) that see
# its centre, with those frames' poses and depth from the dataset's files (the training's
# crops were placed the same way: ``nerfels mine``).  Which frames:
#
# 1. **Candidates** (``candidate_frames``): every frame of the sequence but the reference,
#    **the query**, and every frame within ``exclude`` positions of the query in the
#    sequence (``inversion_views_exclude``, default 4: a view that nearly repeats the query
#    would hand the solve the query's own appearance and that frame's file pose; holo-22's
#    pairs lie 2--8 positions apart, so 4 keeps out every frame nearer the query than a
#    typical reference).  ``choose_views`` refuses a candidate list holding the query.
# 2. **Geometry** (poses only, no image read): the centre in front of the frame's camera
#    (``z > 1.05 r_s``: the whole sphere, as a crop needs), projecting inside its image,
#    and seen within ``max_deg`` (30 degrees) of the reference's viewing direction at the
#    centre (wider views see another side of the surface and more occlusion).
# 3. **Spread**: greedily the candidate whose viewing direction at the centre is farthest
#    from every direction chosen so far (the reference's first), at least ``min_deg`` (3
#    degrees) from each (a near copy of a chosen view adds little); the sequence order
#    breaks ties.
# 4. **Visibility** (that frame's depth, read only for the frames step 3 offers):
#    ``visible_nerfels`` (above), the test ``nerfels-known`` asks of the
#    reference: the frame's depth at the centre's pixel valid and within ``depth_tol``
#    (0.1 m) of the centre's z, and at least half of the sphere's footprint not behind a
#    nearer surface.  A frame failing it is dropped and step 3 goes on.


@dataclass(frozen=True)
class ViewConfig(Config):
    """How a Nerfel's other views are chosen (the comment above, steps 1--4).

    Attributes:
        views: ``K``, the views per Nerfel, the reference's included (1: the reference alone).
        exclude: frames within this many sequence positions of the query are never used.
        max_deg: the widest angle at the centre between a view's and the reference's rays.
        min_deg: the narrowest angle between two chosen views' rays at the centre.
        depth_tol: metres, the visibility test's depth tolerance.
        share: the visibility test's share of the footprint not behind a nearer surface.
    """

    views: int = 1
    exclude: int = 4
    max_deg: float = 30.0
    min_deg: float = 3.0
    depth_tol: float = 0.1
    share: float = 0.5

    def __post_init__(self) -> None:
        def is_int(v, lo):
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo

        check_fields(self, [
            ("views", is_int(self.views, 1) and self.views <= 16, "an integer in [1, 16]"),
            ("exclude", is_int(self.exclude, 0), "an integer >= 0 (sequence positions)"),
            ("max_deg", 0 < self.max_deg <= 90, "in (0, 90] degrees"),
            ("min_deg", 0 <= self.min_deg < self.max_deg, "in [0, max_deg) degrees"),
            ("depth_tol", math.isfinite(self.depth_tol) and self.depth_tol > 0, "> 0 (metres)"),
            ("share", 0 <= self.share <= 1, "in [0, 1]"),
        ])


def candidate_frames(names: Sequence[str], ref: str, query: str, exclude: int) -> list[str]:
    """The frames of ``names`` (a sequence's, in order) a Nerfel's other views may come
    from: all but ``ref``, ``query`` and the frames within ``exclude`` positions of
    ``query`` (the comment above ``ViewConfig``, step 1).  ValueError when ``ref`` or ``query`` is not in
    ``names``."""
    names = list(names)
    for what, name in (("reference", ref), ("query", query)):
        if name not in names:
            raise ValueError(f"the {what} frame {name!r} is not in the sequence the views come from")
    q = names.index(query)
    return [n for i, n in enumerate(names) if n != ref and n != query and abs(i - q) > exclude]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # [..., 3] unit, [..., 3] unit -> [...]
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def choose_views(centre_world: np.ndarray,  # [3] the Nerfel's centre in the world
                 T_world_ref: np.ndarray,  # [4, 4]
                 candidates: Sequence[str],
                 poses: dict[str, np.ndarray],  # name -> [4, 4] T_world_cam (the file poses)
                 K: np.ndarray,  # [3, 3] the frames' intrinsics
                 width: int, height: int, radius: float, config: ViewConfig, query: str,
                 depth_of: Callable[[str], np.ndarray],  # name -> [H, W] metres, 0 = invalid
                 ) -> list[str]:
    """Up to ``config.views - 1`` frames of ``candidates`` that see the centre (the comment
    above ``ViewConfig``, steps 2--4), in the order chosen.  **ValueError** when ``query`` is among
    the candidates: a Nerfel is never fitted to the query frame."""
    from nerfels.geometry.numpy_ops import invert_pose

    if query in candidates:
        raise ValueError(f"the query frame {query!r} is among the candidate views: refused (a Nerfel is never "
                         f"fitted to the frame whose pose is being solved)")
    want = int(config.views) - 1
    if want <= 0 or not len(candidates):
        return []
    c = np.asarray(centre_world, np.float64).reshape(3)
    T = np.stack([np.asarray(poses[n], np.float64) for n in candidates])  # [M, 4, 4]
    c_cam = (invert_pose(T) @ np.append(c, 1.0))[:, :3]  # [M, 3] the centre in each candidate camera
    z = c_cam[:, 2]
    front = z > 1.05 * radius
    zs = np.where(front, z, 1.0)
    uv = c_cam[:, :2] / zs[:, None] * np.diag(K)[:2] + K[:2, 2]
    inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] < width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < height - 0.5)
    dirs = T[:, :3, 3] - c
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    d_ref = np.asarray(T_world_ref, np.float64)[:3, 3] - c
    d_ref /= np.linalg.norm(d_ref)
    ok = inside & (_angle_deg(dirs, d_ref[None]) <= config.max_deg)
    chosen_dirs, out = [d_ref], []
    left = list(np.flatnonzero(ok))
    T_cn = np.eye(4)
    T_cn[:3, 3] = c
    while left and len(out) < want:
        far = np.array([_angle_deg(dirs[j][None], np.stack(chosen_dirs)).min() for j in left])  # [L]
        k = int(np.argmax(far))  # the first of the farthest: the sequence order breaks ties
        if far[k] < config.min_deg:
            break
        j = left.pop(k)
        vis = visible_nerfels(T_cn[None], T[j], K, depth_of(candidates[j]), radius, config.depth_tol, config.share)
        if len(vis.index):
            out.append(candidates[j])
            chosen_dirs.append(dirs[j])
    return out


class ViewSource:
    """Other views of the selected Nerfels for ``invert_keypoints(..., views=...)``: the
    frames of ``dataset`` (a path, opened once) chosen by ``choose_views``, their crops cut
    as the reference's (``reference_crop`` around the centre's projection) and stacked with
    it (``stack_views``).  ``used`` keeps, per keypoint, the frames each Nerfel was fitted to
    (the reference first)."""

    def __init__(self, dataset: str, config: ViewConfig):
        from nerfels.data.collection import open_dataset

        if not str(dataset):
            raise ConfigError("nerfels option 'inversion_views' > 1 needs 'inversion_views_dataset': the dataset "
                              "the other views come from (the sequence being evaluated)")
        seq = open_dataset(dataset)
        if not hasattr(seq, "poses"):
            raise ConfigError(f"nerfels option 'inversion_views_dataset': {dataset!r} is a collection of scenes; "
                              f"name one sequence")
        self.seq, self.config = seq, config
        self.poses = {n: np.asarray(seq.poses[i], np.float64) for i, n in enumerate(seq.names)}

    def bind(self, ref, query, camera, crop_size: int, radius: float, antialias: bool) -> "BoundViews":
        """The callable ``invert_keypoints`` takes for the pair ``(ref, query)`` (``Frame``s)."""
        return BoundViews(self, ref, query, camera, int(crop_size), float(radius), bool(antialias))


@dataclass(eq=False)
class BoundViews:
    """``ViewSource.bind``'s callable: ``(i, crop) -> stacked crop``; ``used[i]`` the frames."""

    source: ViewSource
    ref: Any
    query: Any
    camera: Any
    crop_size: int
    radius: float
    antialias: bool

    def __post_init__(self) -> None:
        self.used: dict[int, list[str]] = {}
        self.candidates = candidate_frames(self.source.seq.names, self.ref.name, self.query.name,
                                           self.source.config.exclude)
        self.T_world_ref = np.asarray(self.ref.T_world_cam, np.float64)

    def __call__(self, i: int, crop):
        from nerfels.geometry import PinholeCamera
        from nerfels.geometry.numpy_ops import invert_pose
        from nerfels.solve.inversion import reference_crop, stack_views

        seq, cfg = self.source.seq, self.source.config
        c_ref = crop.center_cam.double().numpy()
        c_w = self.T_world_ref[:3, :3] @ c_ref + self.T_world_ref[:3, 3]
        names = choose_views(c_w, self.T_world_ref, self.candidates, self.source.poses, seq.K, seq.width,
                             seq.height, self.radius, cfg, self.query.name, lambda n: seq[n].depth)
        crops, T_rv, used = [crop], [np.eye(4)], [self.ref.name]
        T_ref_world = invert_pose(self.T_world_ref)
        for n in names:
            f = seq[n]
            T_vw = invert_pose(np.asarray(f.T_world_cam, np.float64))
            c_v = T_vw[:3, :3] @ c_w + T_vw[:3, 3]
            cam = PinholeCamera.from_K(f.K, f.width, f.height)
            xy = np.array([cam.fx * c_v[0] / c_v[2] + cam.cx, cam.fy * c_v[1] / c_v[2] + cam.cy])
            try:
                crops.append(reference_crop(f.rgb, f.depth, cam, xy, float(c_v[2]), self.radius, self.crop_size,
                                            antialias=self.antialias))
            except ValueError:  # the sphere not entirely in front of that camera: no crop
                continue
            T_rv.append(T_ref_world @ np.asarray(f.T_world_cam, np.float64))
            used.append(n)
        self.used[i] = used
        return crop if len(crops) == 1 else stack_views(crops, T_rv, used)


__all__ = ["NerfelSource", "inversion_config", "load_nerfel_model", "PATCH_DEFAULTS", "PAIR_INVERSION", "RENDERERS",
           "RENDERER_PARTS", "VisibleNerfels", "footprint_points", "footprint_share", "visible_nerfels", "ViewConfig",
           "ViewSource", "BoundViews", "candidate_frames", "choose_views", "VIEW_OPTIONS"]
