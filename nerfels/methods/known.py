"""The ``nerfels-known`` method: Nerfels whose codes and canonical poses are known (paper, section 6.3).

The paper's "Nerfels vs. Planar patches" ablation "by-passes optimising the code and
codes' pose and assumes these were recovered".  Here they are the training ones: the
model (``model.pt``) stores every mined Nerfel's code ``c_i`` and canonical frame
``T_world_nerfel_i`` in world coordinates, and the reference frame's pose (known, as in
the ``nerfels`` method: the reference is a mapped frame) brings them into the reference
camera, ``T_ref_nerfel_i = inv(T_world_ref) @ T_world_nerfel_i``.  Per pair:

1. ``features``, ``pnp``: exactly the ``pnp`` method; its pose is ``T_query_ref_init``.
2. ``select`` (``visible_nerfels``, ``select_known_nerfels``): the training Nerfels
   visible in the reference frame -- centre ``z > 1.05 r_s`` (the whole sphere in
   front, as the ``nerfels`` method asks of keypoints), centre projecting inside the
   image, and depth-consistent: the reference depth at the centre's nearest pixel is
   valid and within ``visible_depth_tol`` (0.1 m) of the centre's z (an occluded Nerfel
   fails it), and so is most of its footprint: of the sphere's cross-section facing the
   reference camera (``footprint_points``: a 7 x 7 grid over the disc of radius ``r_s``
   through the centre, perpendicular to its viewing ray, 29 points), at least
   ``visible_share`` (0.5) of the samples inside the image with valid depth see no
   surface in front of the sphere (depth ``>= z - r_s - visible_depth_tol``; a Nerfel
   whose centre is seen but whose patch is mostly hidden behind a nearer surface fails
   it) -- whose sphere is also in front of the query camera at the PnP pose (the
   query pixels are chosen there).  Of these, the 8 x 6 grid selection of
   ``nerfels.solve.select_keypoints`` keeps ``n_select`` (6), one per cell, scored by
   minus the reference-pixel distance from the Nerfel's centre to the nearest PnP-inlier
   keypoint: Nerfels were mined at keypoints, and the one a current match anchors is the
   one the ``nerfels`` method would have recovered there.
3. ``bake``, ``refine``: the ``nerfels`` method's own (``NerfelSource.nerfel_patches``:
   baked grids, ``NerfelPatches``, Eq. 3) with the selected training codes and frames.

Options: everything ``nerfels.methods.refine`` takes (``preset``, ``lambda_photo``,
``iters``, ..., ``reprojection``, ``init_perturb_m``, ``init_perturb_deg``,
``n_select``, ``grid`` and the ``pnp`` method's options), the ``nerfels`` method's
rendering options ``renderer``, ``bake_resolution``, ``patch_size``,
``render_coarse``, ``render_fine``, ``mlp_view``, ``bake_colour``, ``bake_density``, ``view_from``, ``visible_depth_tol``
(metres) and ``visible_share``.

``extras``: the ``pnp`` extras plus ``n_visible`` (Nerfels passing step 2 in both
frames), ``n_selected``, ``nerfel_index`` (training indices of the selected Nerfels),
``selected`` (their centres' reference pixels), ``anchor_px`` (their scores' distances),
``iterations``, ``loss_initial`` / ``loss_final``, ``refine`` and the configs used.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.methods.base import MethodContext
# the visibility test lives beside the nerfels method, which uses it for a Nerfel's other views too
from nerfels.methods.nerfels import (FOOTPRINT_GRID, PATCH_DEFAULTS, VISIBLE_SHARE, NerfelSource, VisibleNerfels,
                                     _pixels_in_image, footprint_points, footprint_share, visible_nerfels)
from nerfels.methods.refine import PatchStage, register_patch_method
from nerfels.methods.stages import PairFailed

KNOWN_DEFAULTS: dict[str, Any] = {
    **{k: PATCH_DEFAULTS[k] for k in ("renderer", "bake_resolution", "patch_size", "render_coarse", "render_fine",
                                      "mlp_view", "bake_colour", "bake_density", "view_from")},
    "visible_depth_tol": 0.1,
    "visible_share": VISIBLE_SHARE,
}
def select_known_nerfels(vis: VisibleNerfels, T_query_ref_init: np.ndarray,  # [4, 4]
                         width_query: int, height_query: int, K_query: np.ndarray,  # [3, 3]
                         anchors_ref: np.ndarray,  # [M, 2] PnP-inlier reference keypoints
                         width_ref: int, height_ref: int, radius: float, selection) -> tuple[np.ndarray, np.ndarray]:
    """``(rows [k], anchor distances [k])``: rows of ``vis`` chosen by the grid selection
    among the Nerfels in front of the query camera at ``T_query_ref_init`` with their
    centre inside the query image (module docstring, step 2), best first."""
    from nerfels.solve.selection import select_keypoints

    cq = (np.asarray(T_query_ref_init, np.float64) @ vis.T_ref_nerfel)[:, :3, 3]  # [K, 3] centres in the query
    front = cq[:, 2] > 1.05 * radius
    zs = np.where(front, cq[:, 2], 1.0)
    _, inside = _pixels_in_image(np.column_stack([cq[:, :2], zs]), K_query, width_query, height_query)
    usable = front & inside
    anchors = np.asarray(anchors_ref, np.float64).reshape(-1, 2)
    if len(anchors) == 0 or len(vis.index) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    dist = np.sqrt(((vis.xy_ref[:, None, :] - anchors[None]) ** 2).sum(-1)).min(1)  # [K] px
    rows = select_keypoints(vis.xy_ref, -dist, usable, width_ref, height_ref, selection)
    return rows, dist[rows]


@register_patch_method("nerfels-known")
class KnownNerfelSource(NerfelSource):
    """The training Nerfels visible in the reference, chosen by the grid selection
    anchored at PnP inliers (module docstring, step 2), baked and rendered as the
    ``nerfels`` method's (``NerfelSource.nerfel_patches``).  ``options``: the
    ``KNOWN_DEFAULTS`` keys, converted."""

    defaults = KNOWN_DEFAULTS
    model_method = "nerfels-known"
    strategies = ("keypoints",)  # the patches are the training Nerfels, anchored at PnP inliers

    def __init__(self, options: dict[str, Any], context: MethodContext, model=None):
        tol = float(options["visible_depth_tol"])
        if not (np.isfinite(tol) and tol > 0):
            raise ConfigError(f"nerfels-known option 'visible_depth_tol': expected a number > 0 (metres), got {tol!r}")
        share = float(options["visible_share"])
        if not 0 <= share <= 1:  # NaN fails too
            raise ConfigError(f"nerfels-known option 'visible_share': expected a number in [0, 1], got {share!r}")
        super().__init__(options, context, model)
        self.memo = None  # nothing is inverted; the training codes' bake is cheap
        self.depth_tol, self.visible_share = tol, share

    def select(self, st, ref: Frame, query: Frame, selection, stage: PatchStage) -> VisibleNerfels:
        """The chosen rows of the reference's visible training Nerfels; ``PairFailed``
        without the reference's pose and depth, or when none is visible."""
        if ref.T_world_cam is None or not np.isfinite(ref.T_world_cam).all() or ref.depth is None:
            raise PairFailed("nerfels-known needs the reference frame's pose and depth")
        model, r = self.model, float(self.model.radius)
        vis = visible_nerfels(model.T_world_nerfel.numpy(), ref.T_world_cam, ref.K, ref.depth, r, self.depth_tol,
                              self.visible_share)
        if len(vis.index) == 0:
            # not a pair without texture: a model of another scene (or another world frame)
            raise PairFailed(f"none of the model's {model.n_nerfels} training Nerfels is visible in reference "
                             f"{ref.name} (is the model trained on this sequence, in its world frame?)")
        anchors = st.matches.xy_ref[st.inliers]
        rows, anchor_px = select_known_nerfels(vis, st.pnp.T_query_ref, query.width, query.height, query.K, anchors,
                                               ref.width, ref.height, r, selection)
        if len(rows) == 0:
            # nothing to render: an `ok` here would be PnP's pose under the method's name (a
            # model of another scene whose few Nerfels pass the depth test by chance did so)
            raise PairFailed(f"none of the {len(vis.index)} training Nerfels visible in reference {ref.name} "
                             f"lies in front of query {query.name} inside its image at the PnP pose "
                             f"(is the model trained on this sequence, in its world frame?)")
        chosen = vis.subset(rows)
        stage.extras.update(n_visible=int(len(vis.index)), nerfel_index=chosen.index, anchor_px=anchor_px)
        return chosen

    def build(self, ref: Frame, query: Frame, chosen: VisibleNerfels, stage: PatchStage | None = None):
        """``nerfel_patches`` of the chosen training codes (with their textures) and frames."""
        import torch

        from nerfels.geometry.camera import PinholeCamera

        stage = stage or PatchStage.quiet()
        latents = self.model.latents  # codes with their textures, built once
        codes = [latents[int(i)] for i in chosen.index]
        poses = [torch.from_numpy(T.copy()) for T in chosen.T_ref_nerfel]
        cam_query = PinholeCamera.from_K(query.K, query.width, query.height)
        return self.nerfel_patches(stage.st, cam_query, codes, poses, stage)


__all__ = ["KnownNerfelSource", "VisibleNerfels", "footprint_points", "footprint_share", "select_known_nerfels",
           "visible_nerfels", "KNOWN_DEFAULTS"]
