"""The ``planar`` method: PnP refined with planar patches (paper ablation).

Each selected keypoint carries a ``patch_size x patch_size`` reference patch (default
32) on a plane through its 3D point, warped into the query at the current pose
(``nerfels.solve.patches.PlanarPatches``); the rest is ``nerfels.methods.refine``.
``plane``: ``fronto`` (default, the paper's: orthogonal to the reference camera, the
plane-induced homography), ``fit`` (the normal fitted to the reference depth in the
patch) or ``depth`` (each patch pixel at the reference depth map's own value).
"""

from __future__ import annotations

from nerfels.methods.refine import PatchSource, register_patch_method


@register_patch_method("planar")
class PlanarSource(PatchSource):
    """``PlanarPatches``: each selected keypoint's planar reference patch."""

    defaults = {"patch_size": 32, "plane": "fronto"}

    def __init__(self, options, context):
        from nerfels.errors import ConfigError, did_you_mean
        from nerfels.solve.patches import PLANES

        super().__init__(options, context)
        if self.options["plane"] not in PLANES:  # fails here, not on the first pair
            raise ConfigError(f"planar option 'plane': expected one of {', '.join(PLANES)}, "
                              f"got {self.options['plane']!r}{did_you_mean(self.options['plane'], PLANES)}")

    def build(self, ref, query, chosen, stage=None):
        from nerfels.solve.patches import PlanarPatches, image_tensor

        return PlanarPatches(image_tensor(ref.rgb), chosen.xy_ref, chosen.depth_ref, chosen.camera_ref,
                             chosen.camera_query, size=self.options["patch_size"], plane=str(self.options["plane"]),
                             ref_depth=ref.depth)
