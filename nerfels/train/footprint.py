"""Memory footprint of a Nerfel model against the scene's dense point cloud and crops.

* model: decoder parameters + codes + canonical frames, at their stored dtypes;
* dense coloured point cloud: every valid depth pixel of the frames used, back-projected,
  at 15 bytes a point (xyz float32 + rgb uint8);
* mined crops: the bytes of the crop arrays (rgb, depth, mask, K_crop, T_nerfel_cam).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

POINT_BYTES = 15  # 3 x float32 + 3 x uint8


@dataclass(frozen=True)
class Footprint:
    """Bytes of each representation of one scene (module docstring)."""

    decoder_bytes: int
    codes_bytes: int
    frames_bytes: int
    model_bytes: int
    n_params: int
    dense_points: int
    dense_cloud_bytes: int
    crops_bytes: int

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model_vs_cloud"] = self.model_bytes / self.dense_cloud_bytes if self.dense_cloud_bytes else None
        d["model_vs_crops"] = self.model_bytes / self.crops_bytes if self.crops_bytes else None
        return d


def count_valid_depth(sequence, frames, progress: bool = False) -> int:
    """Valid (``> 0``, finite) depth pixels over ``frames`` of ``sequence`` (a bar only with ``progress``)."""
    from nerfels.progress import progress as progress_bar

    total = 0
    for f in progress_bar(list(frames), desc="footprint: depth", unit="frame", leave=False, disable=not progress):
        d = sequence[int(f)].depth
        total += int(np.count_nonzero(np.isfinite(d) & (d > 0)))
    return total


def footprint(model, mined, dense_points: int) -> Footprint:
    """The footprint of ``model`` (a ``NerfelModel``) trained on ``mined``."""
    params = list(model.decoder.parameters())
    dec = sum(p.numel() * p.element_size() for p in params)
    latents = model.latents  # codes, with the textures of a textured model
    codes = latents.numel() * latents.element_size()
    frames = model.T_world_nerfel.numel() * model.T_world_nerfel.element_size()
    crops = sum(np.asarray(getattr(mined, k)).nbytes for k in ("rgb", "depth", "mask", "K_crop", "T_nerfel_cam"))
    return Footprint(decoder_bytes=int(dec), codes_bytes=int(codes), frames_bytes=int(frames),
                     model_bytes=int(dec + codes + frames), n_params=int(sum(p.numel() for p in params)),
                     dense_points=int(dense_points), dense_cloud_bytes=int(dense_points * POINT_BYTES),
                     crops_bytes=int(crops))
