"""The ``planar`` method: PnP refined with fronto-parallel planar patches (paper ablation).

Each selected keypoint carries a ``patch_size x patch_size`` reference patch (default
32) on the plane through its 3D point orthogonal to the reference camera, warped into
the query by the plane-induced homography at the current pose
(``nerfels.solve.patches.PlanarPatches``); the rest is ``nerfels.methods.refine``.
"""

from __future__ import annotations

from nerfels.methods.refine import PatchSource, register_patch_method


@register_patch_method("planar")
class PlanarSource(PatchSource):
    """``PlanarPatches``: each selected keypoint's fronto-parallel reference patch."""

    defaults = {"patch_size": 32}

    def build(self, ref, query, chosen, stage=None):
        from nerfels.solve.patches import PlanarPatches, image_tensor

        return PlanarPatches(image_tensor(ref.rgb), chosen.xy_ref, chosen.depth_ref, chosen.camera_ref,
                             chosen.camera_query, size=self.options["patch_size"])
