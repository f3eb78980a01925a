"""The ``planar`` method: PnP refined with fronto-parallel planar patches (paper ablation).

Each selected keypoint carries a ``patch_size x patch_size`` reference patch (default
32) on the plane through its 3D point orthogonal to the reference camera, warped into
the query by the plane-induced homography at the current pose
(``nerfels.solve.patches.PlanarPatches``); the rest is ``nerfels.methods.refine``.
"""

from __future__ import annotations

from nerfels.methods import register
from nerfels.methods.base import MethodContext
from nerfels.methods.refine import RefineMethod, SelectedKeypoints, make_refine_method

PATCH_DEFAULTS = {"patch_size": 32}


def build_planar_patches(ref, query, chosen: SelectedKeypoints, options: dict):
    from nerfels.solve.patches import PlanarPatches, image_tensor

    return PlanarPatches(image_tensor(ref.rgb), chosen.xy_ref, chosen.depth_ref, chosen.camera_ref,
                         chosen.camera_query, size=options["patch_size"])


@register("planar")
def make_planar(context: MethodContext) -> RefineMethod:
    """Factory for ``get_method("planar", context)``."""
    return make_refine_method("planar", context, build_planar_patches, PATCH_DEFAULTS)
