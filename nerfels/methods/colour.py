"""The ``colour`` method: PnP refined with the paper's naive colour baseline.

Each selected keypoint carries its reference colours (a ``(2r+1)^2`` footprint,
``footprint_radius`` option, default 1) that are compared with the query image around
the keypoint's projection (``nerfels.solve.patches.ColourPatches``); the rest is
``nerfels.methods.refine`` (options, stages, extras).
"""

from __future__ import annotations

from nerfels.methods import register
from nerfels.methods.base import MethodContext
from nerfels.methods.refine import RefineMethod, SelectedKeypoints, make_refine_method

PATCH_DEFAULTS = {"footprint_radius": 1}


def build_colour_patches(ref, query, chosen: SelectedKeypoints, options: dict):
    from nerfels.solve.patches import ColourPatches, image_tensor

    return ColourPatches(image_tensor(ref.rgb), chosen.xy_ref, chosen.points_ref, chosen.camera_query,
                         footprint_radius=options["footprint_radius"])


@register("colour")
def make_colour(context: MethodContext) -> RefineMethod:
    """Factory for ``get_method("colour", context)``."""
    return make_refine_method("colour", context, build_colour_patches, PATCH_DEFAULTS)
