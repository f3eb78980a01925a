"""Nerfel/oracle hybrids: a Nerfel's geometry with the reference's colour, or the reverse.

A Nerfel's render in the query is a density (where its surface is) and a colour (what
that surface looks like).  The oracle (``nerfels.solve.splat``: the reference's own
RGB-D splatted) has the true surface and the true colour.  To tell which half of the
Nerfels' render moves their photometric minimum away from the oracle's
(docs/results.md §3.71), the two halves are swapped on the *same* centres and query
pixels (the Nerfels'):

- ``geometry="field"``, ``appearance="reference"`` (``ReferenceColourPatches``): the
  Nerfels' density rendered as usual, but every sample ``x_i`` of a ray coloured by the
  reference image at its reference projection,

      c_i = I_ref(pi_ref(T_ref_nerfel_k x_i)),   rgb = sum_i w_i c_i  (+ (1 - alpha) b)

  (projective texturing of the reference onto the Nerfel's surface).  Where the
  Nerfel's surface is the true one this is the oracle's colour; where it is off, the
  colour slides with the depth error exactly as a wrong surface would make it slide:
  only the geometry differs from the oracle.
- ``geometry="depth"`` (``depth_patches``): the oracle's splat of the reference depth's
  points within ``r_s`` of each Nerfel's centre, on the Nerfels' query pixels, with its
  points coloured by the reference image (``appearance="reference"``: the oracle on the
  Nerfels' centres and pixels, docs/results.md §3.67's ``S@N``) or by Nerfel ``k``'s own
  render in the reference camera at the point's pixel (``appearance="field"``: the
  Nerfel's colour on the true surface; composited over the model's background, as the
  Nerfel shows it there).  Only the colour differs from the oracle.

Both are patch models for the joint solver (``predict``; ``ReferenceColourPatches``
also the per-ray reverse Jacobian of ``NerfelPatches``).  Tests:
``tests/solve/test_hybrid_patches.py`` (the reference colour through an exact plane
against the oracle's colour, gradients against finite differences, the recoloured
splat against the Nerfel's reference render).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import torch
from torch import Tensor

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_inverse
from nerfels.render.baked import HybridField
from nerfels.render.volume import RenderOutput, render_nerfels
from nerfels.solve.nerfel_patches import NerfelPatches
from nerfels.solve.patches import sample_bilinear
from nerfels.solve.splat import SplatConfig, SplatPatches

GEOMETRIES = ("field", "depth")
APPEARANCES = ("field", "reference")


class ReferenceColourField:
    """A ``RadianceField`` over block indices (as ``HybridField``'s ``code``): the density
    of ``field``, the colour of the reference image at each sample's projection into the
    reference camera (module docstring).

    Args:
        field: the density's source (a ``HybridField`` / ``BakedField``), called with the
            same ``(x, d, code)``; its colour is discarded.
        T_ref_nerfel: ``[K, 4, 4]`` the Nerfels' frames in the reference camera.
        ref_image: ``[3, H, W]`` in ``[0, 1]``.
        camera_ref: the reference camera.
        radius: ``r_s`` (``x`` is the canonical point over ``r_s``).
    """

    def __init__(self, field, T_ref_nerfel: Tensor, ref_image: Tensor, camera_ref: PinholeCamera, radius: float):
        self.field = field
        self.T = torch.as_tensor(T_ref_nerfel, dtype=torch.float64)
        self.image = ref_image
        self.camera = camera_ref
        self.radius = float(radius)
        self._cast: dict = {}  # dtype -> (T, image) in that dtype

    def _in(self, dtype) -> tuple[Tensor, Tensor]:
        if dtype not in self._cast:
            self._cast[dtype] = (self.T.to(dtype), self.image.to(dtype))
        return self._cast[dtype]

    def __call__(self, x: Tensor,  # [P, S, 3] normalised canonical points
                 d: Tensor,  # [P, 1, 3]
                 code: Tensor,  # [P, 1, 1] float block index
                 *, fine: bool = False, density_noise: Tensor | None = None) -> tuple[Tensor, Tensor]:
        if density_noise is not None:
            raise ValueError("a hybrid field is rendered with train=False")
        sigma, _ = self.field(x, d, code, fine=fine)
        T, img = self._in(x.dtype)
        Tk = T[code[:, 0, 0].round().long()]  # [P, 4, 4]
        X = (x * self.radius) @ Tk[:, :3, :3].transpose(-1, -2) + Tk[:, None, :3, 3]  # [P, S, 3] reference camera
        z = X[..., 2].clamp_min(1e-6)  # the sphere lies in front of the reference (selection: depth > 1.05 r_s)
        c = self.camera
        uv = torch.stack([c.fx * X[..., 0] / z + c.cx, c.fy * X[..., 1] / z + c.cy], -1)  # [P, S, 2]
        rgb, _ = sample_bilinear(img, uv)  # border-clamped outside the image
        return sigma, rgb


class ReferenceColourPatches(NerfelPatches):
    """``NerfelPatches`` whose colour is the reference image projected onto the Nerfels'
    density (module docstring): the same pixels, mask rule and Jacobian as ``base``."""

    def __init__(self, base: NerfelPatches, ref_image: Tensor,  # [3, H, W] in [0, 1]
                 camera_ref: PinholeCamera):
        self.__dict__.update(copy.copy(base).__dict__)
        self._retained = None
        self.ref_image = torch.as_tensor(ref_image).detach()
        self.camera_ref = camera_ref
        self.pure = None  # always this class's own _render

    def _render(self, T_nq: Tensor, o: Tensor, d: Tensor, *, reuse_backward: bool) -> RenderOutput:
        vd = None if self.view_dirs is None else self.view_dirs.to(self.dtype)
        dens = HybridField(self.decoder, self.baked, self._codes, density=self.density, colour=self.density,
                           view_dirs=vd, reuse_backward=reuse_backward)
        field = ReferenceColourField(dens, self.T_ref_nerfel, self.ref_image, self.camera_ref, self.render.radius)
        index = torch.arange(self.n_patches, dtype=self.dtype)[:, None]  # [K, 1] block indices
        return render_nerfels(field, index, T_nq, o, d, self.render, train=False).final

    def windowed(self, alpha: float):
        raise ConfigError("nerfels option appearance=reference does not take pe_anneal")

    def config(self) -> dict:
        return {**super().config(), "geometry": "field", "appearance": "reference"}


def nerfel_reference_colours(base: NerfelPatches, points_ref: Tensor,  # [K, N, 3] reference camera
                             valid: Tensor,  # [K, N] bool
                             ) -> Tensor:
    """``[K, N, 3]`` float64: Nerfel ``k`` alone rendered in the reference camera along
    the ray through each of its points (its own render there, composited over the
    background); 0 where not ``valid``."""
    vd = None if base.view_dirs is None else base.view_dirs.to(base.dtype)
    field = HybridField(base.decoder, base.baked, base._codes, density=base.density, colour=base.colour,
                        view_dirs=vd)
    T_nr = se3_inverse(base.T_ref_nerfel).to(base.dtype)  # [K, 4, 4] reference camera -> Nerfel
    out = torch.zeros(points_ref.shape, dtype=torch.float64)
    with torch.no_grad():
        for k in range(base.n_patches):
            ix = torch.nonzero(valid[k], as_tuple=True)[0]
            if ix.numel() == 0:
                continue
            dk = points_ref[k, ix].to(base.dtype)  # rays from the reference centre through the points
            r = render_nerfels(field, torch.tensor([[float(k)]], dtype=base.dtype), T_nr[k:k + 1],
                               torch.zeros_like(dk), dk, base.render, train=False).final
            out[k, ix] = (r.rgb + (1 - r.alpha[..., None]) * base.background).to(torch.float64)
    return out


def depth_patches(base: NerfelPatches, ref_image: Tensor,  # [3, H, W] in [0, 1]
                  depth_ref: np.ndarray,  # [H, W] metres, 0 = invalid
                  camera_ref: PinholeCamera, appearance: str, config: SplatConfig | None = None) -> SplatPatches:
    """The oracle's splat of the reference depth around the Nerfels' centres, on their query
    pixels, coloured by the reference (``appearance="reference"``) or by each Nerfel's own
    reference render (``"field"``; module docstring)."""
    if appearance not in APPEARANCES:
        raise ConfigError(f"depth_patches: appearance must be one of {', '.join(APPEARANCES)}, got {appearance!r}")
    cfg = config or SplatConfig(radius=float(base.render.radius), patch_size=base.size)
    if abs(cfg.radius - float(base.render.radius)) > 1e-12 or cfg.patch_size != base.size:
        raise ValueError("depth_patches: the splat's radius and patch size must be the Nerfels'")
    centres = base.T_ref_nerfel[:, :3, 3].numpy()
    sp = SplatPatches(ref_image, depth_ref, centres, camera_ref, base.camera, cfg)
    sp.uv, sp.inside = base.uv.clone(), base.inside.clone()  # the Nerfels' own query pixels
    if appearance == "field":
        col = nerfel_reference_colours(base, sp.clouds.points, sp.clouds.valid)
        sp.clouds = dataclasses.replace(sp.clouds, colour=col)
    sp.hybrid = {"geometry": "depth", "appearance": appearance}
    return sp


def hybrid_patches(base: NerfelPatches, geometry: str, appearance: str, ref_image: Tensor, depth_ref,
                   camera_ref: PinholeCamera):
    """The patch model of ``geometry`` x ``appearance`` on ``base``'s Nerfels (module
    docstring); ``base`` itself for ``("field", "field")``."""
    if geometry not in GEOMETRIES or appearance not in APPEARANCES:
        raise ConfigError(f"hybrid patches: geometry must be one of {', '.join(GEOMETRIES)} and appearance one of "
                          f"{', '.join(APPEARANCES)}, got {geometry!r} / {appearance!r}")
    if geometry == "field":
        return base if appearance == "field" else ReferenceColourPatches(base, ref_image, camera_ref)
    return depth_patches(base, ref_image, depth_ref, camera_ref, appearance)


__all__ = ["APPEARANCES", "GEOMETRIES", "ReferenceColourField", "ReferenceColourPatches", "depth_patches",
           "hybrid_patches", "nerfel_reference_colours"]
