"""The ``colour`` method: PnP refined with the paper's naive colour baseline.

Each selected keypoint carries its reference colours (a ``(2r+1)^2`` footprint,
``footprint_radius`` option, default 1) that are compared with the query image around
the keypoint's projection (``nerfels.solve.patches.ColourPatches``); the rest is
``nerfels.methods.refine`` (options, stages, extras).
"""

from __future__ import annotations

from nerfels.methods.refine import PatchSource, register_patch_method


@register_patch_method("colour")
class ColourSource(PatchSource):
    """``ColourPatches``: each selected keypoint's reference footprint."""

    defaults = {"footprint_radius": 1}

    def build(self, ref, query, chosen, stage=None):
        from nerfels.solve.patches import ColourPatches, image_tensor

        return ColourPatches(image_tensor(ref.rgb), chosen.xy_ref, chosen.points_ref, chosen.camera_query,
                             footprint_radius=self.options["footprint_radius"])
