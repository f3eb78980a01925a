"""The ``simulated`` method: PnP refined with simulated Nerfels (paper, "Synthetic Results").

The paper's synthetic experiment replaces the Nerfel decoder by the exact coloured
point cloud around each keypoint, taken from the reference frame's ground-truth depth
and rendered with a differentiable point renderer (Pulsar there,
``nerfels.solve.splat.SplatPatches`` here): what Nerfels would give with a perfect
decoder.  It needs the reference depth only (every RGB-D reference has it), no model.

Per pair: ``features`` and ``pnp`` exactly as the ``pnp`` method, ``select`` (8 x 6
grid, best 6), and ``refine``: Eq. 3 with ``SplatPatches``, whose query pixels are
fixed at the PnP pose (the first pose the optimiser evaluates; with ``regrid=K`` chosen again
where each solve ends, ``nerfels.methods.refine``).  The rest is
``nerfels.methods.refine`` (options ``preset``, ``lambda_photo``, ``iters``, ...,
``n_select``, ``grid`` and the ``pnp`` method's options); the splatting options are
the ``SplatConfig`` fields: ``radius`` (0.3 m), ``patch_size`` (16), ``max_points``
(2048), ``sigma_scale`` (0.5), ``sigma_min_px`` (0.5), ``tau`` (0.02 m),
``mask_alpha`` (0.5), ``neighbours`` (32).  The paper's synthetic settings are
``preset=paper-synthetic`` (lambda 10000, 1000 iterations).
"""

from __future__ import annotations

import dataclasses

from nerfels.errors import DatasetError
from nerfels.methods.refine import PatchSource, register_patch_method


@register_patch_method("simulated")
class SimulatedSource(PatchSource):
    """``SplatPatches``: the reference's exact coloured points around each keypoint."""

    def __init__(self, options, context):
        from nerfels.solve.splat import SplatConfig

        super().__init__(options, context)
        self.config = SplatConfig(**self.options)  # bad splatting options fail here, not on the first pair

    @classmethod
    def option_defaults(cls) -> dict:
        from nerfels.solve.splat import SplatConfig

        return {f.name: f.default for f in dataclasses.fields(SplatConfig)}

    def build(self, ref, query, chosen, stage=None):
        from nerfels.solve.patches import image_tensor
        from nerfels.solve.splat import SplatPatches

        if ref.depth is None or ref.depth.shape != ref.rgb.shape[:2]:
            raise DatasetError(ref.name, f"the simulated method needs the reference frame's depth at the colour "
                                         f"resolution {ref.rgb.shape[:2]}, got "
                                         f"{None if ref.depth is None else ref.depth.shape}")
        return SplatPatches(image_tensor(ref.rgb), ref.depth, chosen.points_ref, chosen.camera_ref,
                            chosen.camera_query, self.config)
