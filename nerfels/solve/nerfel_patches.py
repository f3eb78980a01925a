"""The Nerfel patch model: the photometric term of Eq. 3 rendered by the recovered Nerfels.

After inversion (``nerfels.solve.inversion``) each selected reference keypoint has a
Nerfel: a code ``c_p`` and its canonical frame ``T_ref_nerfel_p`` in the reference
camera.  At a candidate pose ``T_query_ref`` the Nerfels sit at

    T_query_nerfel_p = T_query_ref @ T_ref_nerfel_p

in the query camera, and ``predict`` renders all of them *jointly* (one
``render_nerfels`` / ``render_baked`` call, samples of every sphere a ray meets
composited by depth) into fixed query pixels:

- **pixels** (chosen at the initial PnP pose ``T_query_ref_init``, again only by
  ``choose_pixels``: the ``regrid`` option, ``nerfels.solve.regrid``): for Nerfel
  ``p``, the axis-aligned bounding box of its sphere's projection into the query image
  (exact: the tangent planes through the camera's x and y axes), sampled by a
  ``size x size`` grid of *integer* query pixels -- every pixel when the box is
  smaller than ``size`` pixels per side, otherwise ``size`` evenly spread rounded
  positions.  ``size = patch_size`` bounds the budget to ``size^2`` rays per Nerfel.
  The pixels stay fixed while the pose moves (as in iNeRF); the gradient reaches the
  pose through the rendered colours.
- **colour**: the renderer's premultiplied ``rgb`` composited over the background the
  model was trained with, ``rgb + (1 - alpha) b`` (as in training and inversion).
- **mask** ``M_R``: the rendered ``alpha`` exceeds ``RenderConfig.mask_alpha_threshold``
  (``RenderOutput.mask``; re-evaluated at every pose) and the pixel lies inside the
  query image.  Pixels not covered by any Nerfel do not count.

The field is either the decoder (the MLP, the reference) or the Nerfels baked to voxel
grids (``nerfels.render.baked``, the fast path); both go through the same renderer,
and the test compares this model with ``render_nerfels`` called directly.  Or a hybrid
(``density`` / ``colour``: each ``"baked"`` or ``"mlp"``, ``nerfels.render.baked.HybridField``;
``view_dirs``: the MLP colour shaded along one fixed direction per Nerfel instead of
each query ray's own, ``view_directions``), docs/results.md §3.42.

Nerfel/oracle hybrids (docs/results.md §3.71; the ``nerfels`` method's ``geometry`` and
``appearance`` options), on the Nerfels' own centres and query pixels:

- ``geometry="field"``, ``appearance="reference"`` (``ReferenceColourPatches``): the
  Nerfels' density rendered as usual, but every sample ``x_i`` of a ray coloured by the
  reference image at its reference projection,

      c_i = I_ref(pi_ref(T_ref_nerfel_k x_i)),   rgb = sum_i w_i c_i  (+ (1 - alpha) b)

  (projective texturing of the reference onto the Nerfel's surface).  Where the
  Nerfel's surface is the true one this is the oracle's colour; where it is off, the
  colour slides with the depth error exactly as a wrong surface would make it slide:
  only the geometry differs from the oracle.
- ``geometry="depth"`` (``nerfels.solve.splat.depth_patches``): the oracle's splat of the reference depth's
  points within ``r_s`` of each Nerfel's centre, on the Nerfels' query pixels, with its
  points coloured by the reference image (``appearance="reference"``: the oracle on the
  Nerfels' centres and pixels, docs/results.md §3.67's ``S@N``) or by Nerfel ``k``'s own
  render in the reference camera at the point's pixel (``appearance="field"``: the
  Nerfel's colour on the true surface; composited over the model's background, as the
  Nerfel shows it there).  Only the colour differs from the oracle.

Both are patch models for the joint solver (``predict``; ``ReferenceColourPatches``
also the per-ray reverse Jacobian of ``NerfelPatches``).  Tests:
``tests/solve/test_nerfel_patches_hybrid.py`` (the reference colour through an exact plane
against the oracle's colour, gradients against finite differences, the recoloured
splat against the Nerfel's reference render).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import torch
from torch import Tensor

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.se3 import se3_inverse
from nerfels.render.baked import BakeConfig, BakedGrid, HybridField, bake, check_parts, render_baked, render_hybrid
from nerfels.render.decoder import RadianceField
from nerfels.render.volume import RenderConfig, RenderOutput, render_nerfels
from nerfels.solve.patches import PatchPrediction, inside_bilinear, sample_bilinear


def sphere_bbox(center: np.ndarray,  # [P, 3] sphere centres in the camera frame
                radius: float, camera: PinholeCamera) -> np.ndarray:
    """``[P, 4]`` ``(u0, u1, v0, v1)``: exact pixel bounding boxes of the spheres' images.

    Along ``u`` the extremes are the planes through the camera's ``y`` axis tangent to
    the sphere: angles ``atan2(x, z) -/+ asin(r / sqrt(x^2 + z^2))``; likewise ``v``.
    ValueError where a sphere is not entirely in front of the camera (no finite box).
    """
    c = np.asarray(center, np.float64).reshape(-1, 3)
    boxes = []
    for a, f, p0 in ((0, camera.fx, camera.cx), (1, camera.fy, camera.cy)):
        rho = np.hypot(c[:, a], c[:, 2])
        phi = np.arctan2(c[:, a], c[:, 2])
        with np.errstate(invalid="ignore"):
            half = np.arcsin(np.clip(radius / rho, -1.0, 1.0))
        lo, hi = phi - half, phi + half
        if not ((c[:, 2] > radius) & (lo > -math.pi / 2) & (hi < math.pi / 2)).all():
            raise ValueError(f"a Nerfel sphere of radius {radius} m is not entirely in front of the query camera "
                             f"(centres {c.tolist()})")
        boxes += [f * np.tan(lo) + p0, f * np.tan(hi) + p0]
    return np.stack(boxes, -1)


def _axis_pixels(lo: float, hi: float, size: int) -> np.ndarray:
    """``[size]`` integer pixel positions covering ``[lo, hi]`` (module docstring)."""
    if hi - lo >= size - 1:
        return np.round(np.linspace(lo, hi, size))
    start = math.floor(0.5 * (lo + hi) - 0.5 * (size - 1) + 0.5)
    return start + np.arange(size, dtype=np.float64)


def patch_pixels(center: np.ndarray,  # [P, 3] sphere centres in the query camera frame
                 radius: float, camera: PinholeCamera, size: int) -> np.ndarray:
    """``[P, size * size, 2]`` float64 integer query pixels ``(u, v)`` per Nerfel, rows (v)
    outer, over the bounding box of each sphere's projection (module docstring)."""
    out = []
    for u0, u1, v0, v1 in sphere_bbox(center, radius, camera):
        u = _axis_pixels(u0, u1, size)
        v = _axis_pixels(v0, v1, size)
        vv, uu = np.meshgrid(v, u, indexing="ij")
        out.append(np.stack([uu.reshape(-1), vv.reshape(-1)], -1))
    return np.stack(out)


def bake_nerfels(decoder: RadianceField, codes: Tensor,  # [P, d_c]
                 T_ref_nerfel: Tensor,  # [P, 4, 4]
                 config: BakeConfig) -> BakedGrid:
    """Bake every Nerfel, its colour shaded for the view of the camera ``T_ref_nerfel``
    places it in (``view_origin`` = that camera's centre in the Nerfel frame: the
    reference's, or for ``view_from=start`` the query's start, ``T_query_ref @
    T_ref_nerfel``), into one atlas."""
    T_nr = se3_inverse(T_ref_nerfel.double()).to(codes.dtype)  # [P, 4, 4]
    return BakedGrid.stack([bake(decoder, codes[p], config, view_origin=T_nr[p, :3, 3]) for p in range(len(codes))])


def view_directions(T_cam_nerfel: Tensor,  # [P, 4, 4] the Nerfels in a camera's frame
                    ) -> Tensor:
    """``[P, 3]`` float64: each Nerfel's canonical-frame unit direction of the camera's ray
    toward its origin, the direction ``BakeConfig.colour = "fixed"`` shades its grid for."""
    o = se3_inverse(torch.as_tensor(T_cam_nerfel, dtype=torch.float64))[:, :3, 3]  # camera centres
    n = torch.linalg.vector_norm(o, dim=-1, keepdim=True)
    if bool((n <= 1e-9).any()):
        raise ValueError("a camera centre is a Nerfel origin: no direction toward it")
    return -o / n


class NerfelPatches:
    """Recovered Nerfels rendered into the query image (module docstring).

    Args:
        decoder: the model's decoder (used when ``baked`` is None).
        codes: ``[P, d_c]`` the recovered codes.
        T_ref_nerfel: ``[P, 4, 4]`` the recovered canonical frames in the reference camera.
        T_query_ref_init: ``[4, 4]`` the pose at which the pixels are chosen.
        camera_query: the query camera.
        render: how to sample the spheres (radius = the model's ``r_s``).
        baked: the Nerfels baked with ``bake_nerfels`` (same order), or None for the MLP.
        patch_size: ``size``: at most ``size^2`` query pixels per Nerfel.
        background: grey level the model was trained over.
        density, colour: where each comes from, ``"baked"`` or ``"mlp"`` (default: the
            grid when ``baked`` is given, else the MLP); a hybrid needs both.
        view_dirs: ``[P, 3]`` canonical-frame directions the MLP colour is shaded along
            (``view_directions``), or None: each query ray's own.
    """

    name = "nerfels"

    def __init__(self, decoder: RadianceField | None, codes: Tensor, T_ref_nerfel: Tensor, T_query_ref_init,
                 camera_query: PinholeCamera, render: RenderConfig, *, baked: BakedGrid | None = None,
                 patch_size: int = 16, background: float = 0.0, density: str | None = None,
                 colour: str | None = None, view_dirs: Tensor | None = None):
        if not (isinstance(patch_size, (int, np.integer)) and 2 <= patch_size <= 128):
            raise ConfigError(f"nerfel patches: patch_size must be an integer in [2, 128], got {patch_size!r}")
        P = int(codes.shape[0])
        if codes.dim() != 2 or tuple(T_ref_nerfel.shape) != (P, 4, 4):
            raise ValueError(f"codes must be [P, d_c] and T_ref_nerfel [P, 4, 4], got {tuple(codes.shape)} and "
                             f"{tuple(T_ref_nerfel.shape)}")
        if baked is None and decoder is None:
            raise ValueError("NerfelPatches needs a decoder or baked Nerfels")
        if baked is not None and baked.n_nerfels != P:
            raise ValueError(f"baked holds {baked.n_nerfels} Nerfels but {P} codes were given")
        default = "baked" if baked is not None else "mlp"
        self.density, self.colour = density or default, colour or default
        check_parts("NerfelPatches", self.density, self.colour, has_grid=baked is not None,
                    has_decoder=decoder is not None, grid_name="baked Nerfels", n=P, view_dirs=view_dirs)
        self.view_dirs = None if view_dirs is None else torch.as_tensor(view_dirs).detach()
        # the pure renderers where no hybrid is asked for (bit for bit what they were)
        self.pure = None
        if self.density == self.colour and (self.colour == "baked" or self.view_dirs is None):
            self.pure = self.colour
        self.decoder, self.baked = decoder, baked
        self._codes = codes.detach()
        self.T_ref_nerfel = torch.as_tensor(T_ref_nerfel, dtype=torch.float64).detach()
        self.camera = camera_query
        self.render = render.replace(density_noise_std=0.0)
        self.background = float(background)
        self.size = int(patch_size)
        self.patch_shape = (self.size, self.size)
        self.n_patches = P
        if baked is not None and self.pure == "baked":
            self.dtype = baked.atlas.dtype
        else:
            first = next(iter(decoder.parameters()), None) if hasattr(decoder, "parameters") else None
            self.dtype = first.dtype if first is not None else codes.dtype
        self._retained: tuple | None = None  # predict_retaining's (T, prediction, colour, xi)
        self.choose_pixels(T_query_ref_init)

    def choose_pixels(self, T_query_ref) -> None:
        """Fix the query pixels ``uv [P, S, 2]`` (and their rays) at ``T_query_ref [4, 4]``
        (module docstring): at construction the start pose; ``nerfels.solve.regrid`` chooses
        them again where a solve ended.  A render kept by ``predict_retaining`` is dropped
        (it was rendered on the old pixels)."""
        T = T_query_ref.detach() if isinstance(T_query_ref, Tensor) else T_query_ref
        T0 = torch.as_tensor(np.asarray(T, np.float64))
        centres = (T0 @ self.T_ref_nerfel)[:, :3, 3].numpy()  # [P, 3] in the query camera
        cam = self.camera
        self.uv = torch.from_numpy(patch_pixels(centres, self.render.radius, cam, self.size))  # [P, S, 2]
        _, d = cam.rays(self.uv.reshape(-1, 2), normalize=False)  # [P*S, 3], z = 1
        self.rays_d = d.to(self.dtype)
        self.rays_o = torch.zeros_like(self.rays_d)
        self.inside = inside_bilinear(self.uv, cam.width, cam.height)  # [P, S]
        self._retained = None

    def render_output(self, T_query_ref: Tensor) -> RenderOutput:
        """The final pass of the joint rendering at ``T_query_ref [4, 4]`` over all ``P * S`` rays."""
        T_nq = se3_inverse(T_query_ref.to(torch.float64) @ self.T_ref_nerfel).to(self.dtype)  # [P, 4, 4]
        return self._render(T_nq, self.rays_o, self.rays_d, reuse_backward=False)

    def _render(self, T_nq: Tensor, o: Tensor, d: Tensor, *, reuse_backward: bool) -> RenderOutput:
        """The final pass over rays ``(o, d)`` with the Nerfels at ``T_nq`` (their frames
        from the query camera's), by the pure renderer or the hybrid asked for."""
        if self.pure == "baked":
            return render_baked(self.baked, T_nq, o, d, self.render, reuse_backward=reuse_backward).final
        if self.pure == "mlp":
            return render_nerfels(self.decoder, self._codes.to(self.dtype), T_nq, o, d, self.render).final
        vd = None if self.view_dirs is None else self.view_dirs.to(self.dtype)
        return render_hybrid(self.decoder, self.baked, self._codes, T_nq, o, d, self.render, density=self.density,
                             colour=self.colour, view_dirs=vd, reuse_backward=reuse_backward).final

    def predict(self, T_query_ref: Tensor) -> PatchPrediction:
        out = self.render_output(T_query_ref)
        P, S = self.uv.shape[:2]
        colour = (out.rgb + (1 - out.alpha[..., None]) * self.background).to(torch.float64).reshape(P, S, 3)
        return PatchPrediction(uv=self.uv, colour=colour, mask=out.mask.reshape(P, S) & self.inside)

    def colour_jacobian(self, T_query_ref: Tensor,  # [4, 4]
                        ) -> tuple[Tensor, Tensor]:
        """``(colour [P, S, 3], J [P, S, 3, 6])`` of ``predict_with_jacobian``."""
        pred, J = self.predict_with_jacobian(T_query_ref)
        return pred.colour, J

    def predict_with_jacobian(self, T_query_ref: Tensor,  # [4, 4]
                              ) -> tuple[PatchPrediction, Tensor]:
        """``(predict(T_query_ref), J [P, S, 3, 6])``: the prediction (detached) and its
        colours' exact derivative in the left twist ``xi`` of ``exp(xi) T_query_ref``,
        by reverse mode, one backward pass per colour channel.

        Each query pixel's colour depends on the pose only through its own ray (the
        pixels are fixed; the samples of every Nerfel the ray meets are composited along
        that ray alone).  Moving the Nerfels by ``exp(xi)`` is moving the ray by
        ``exp(-xi)``: origin ``o -> o + o x omega - v``, direction ``d -> d + d x omega``
        to first order, which is all the derivative at ``xi = 0`` sees.  So every ray gets
        its own copy ``xi_r [6]`` of the increment (zeros), the rays are rendered once
        with the Nerfels at ``T_query_ref``, and ``d (sum_r colour_rc) / d xi_r`` is ray
        ``r``'s row of the channel-``c`` Jacobian.  Works for the baked grids, which have
        no forward-mode rule (``grid_sample``), and for the MLP alike; the discrete parts
        (which rays meet which sphere, the mask) are held fixed, as any derivative does.

        When ``predict_retaining`` rendered this very pose last, its render (and graph) is
        used: only the backward passes are left.
        """
        P, S = self.uv.shape[:2]
        kept, self._retained = self._retained, None
        T = T_query_ref.detach().to(torch.float64)
        if kept is not None and torch.equal(kept[0], T):
            _, pred, colour, xi = kept
        else:
            pred, colour, xi = self._render_per_ray(T)
        with torch.enable_grad():
            rows = []
            for c in range(3):
                if colour.requires_grad:
                    (g,) = torch.autograd.grad(colour[:, c].sum(), xi, retain_graph=c < 2, allow_unused=True)
                else:  # no ray meets any sphere: nothing depends on the pose
                    g = None
                rows.append(torch.zeros_like(xi) if g is None else g)
        J = torch.stack(rows, 1).to(torch.float64).reshape(P, S, 3, 6)
        return pred, J

    def predict_retaining(self, T_query_ref: Tensor,  # [4, 4]
                          ) -> PatchPrediction:
        """``predict(T_query_ref)`` (the same values, bit for bit) rendered the way
        ``predict_with_jacobian`` renders, its graph kept for that one pose: a
        Levenberg-Marquardt run that asks for the Jacobian where it last evaluated the
        cost (the noise scales' pose, then every accepted trial) pays the backward passes
        only, not a second render.  One pose is kept, the latest; a call at another pose,
        or ``predict_with_jacobian``, drops it.  Not differentiable (a detached pose)."""
        T = T_query_ref.detach().to(torch.float64)
        self._retained = None
        pred, colour, xi = self._render_per_ray(T)
        self._retained = (T.clone(), pred, colour, xi)
        return pred

    def _render_per_ray(self, T: Tensor,  # [4, 4] float64, detached
                        ) -> tuple[PatchPrediction, Tensor, Tensor]:
        """``(prediction, colour [P * S, 3], xi [P * S, 6])``: the rays rendered with their
        own zero twists ``xi`` (``predict_with_jacobian``), ``colour`` still attached to
        ``xi``'s graph."""
        P, S = self.uv.shape[:2]
        T_nq = se3_inverse(T @ self.T_ref_nerfel).to(self.dtype)  # [P, 4, 4]
        with torch.enable_grad():
            xi = torch.zeros(P * S, 6, dtype=self.dtype, requires_grad=True)
            omega, v = xi[:, :3], xi[:, 3:]
            o = self.rays_o + torch.linalg.cross(self.rays_o, omega) - v
            d = self.rays_d + torch.linalg.cross(self.rays_d, omega)
            # three backward passes follow, one per channel: the lookups' spatial Jacobian once
            out = self._render(T_nq, o, d, reuse_backward=True)
            colour = out.rgb + (1 - out.alpha[..., None]) * self.background  # [P * S, 3]
        pred = PatchPrediction(uv=self.uv, colour=colour.detach().to(torch.float64).reshape(P, S, 3),
                               mask=out.mask.reshape(P, S) & self.inside)
        return pred, colour, xi

    def codes(self) -> Tensor:
        """``[P, d_c]`` the recovered codes (fixed during the pose optimisation)."""
        return self._codes

    def windowed(self, alpha: float) -> "NerfelPatches":
        """The same patches (pixels, codes, poses, bake) with the MLP's point encoding
        windowed at ``alpha`` (``nerfels.render.decoder.WindowedDecoder``, BARF's
        coarse-to-fine weights); the grid of a baked part is the trained field's, unchanged.
        ConfigError when no part comes from the MLP."""
        import copy

        from nerfels.render.decoder import WindowedDecoder

        if "mlp" not in (self.density, self.colour):
            raise ConfigError("nerfel patches: the encoding window needs an MLP density or colour "
                              f"(this renderer is density={self.density}, colour={self.colour})")
        out = copy.copy(self)
        out.decoder = WindowedDecoder(self.decoder, alpha)
        out._retained = None
        out.pe_alpha = float(alpha)
        return out

    def config(self) -> dict:
        renderer = self.pure or {("baked", "mlp"): "baked-density", ("mlp", "baked"): "baked-colour",
                                 ("mlp", "mlp"): "mlp"}[(self.density, self.colour)]
        return {"model": self.name, "patch_size": self.size, "renderer": renderer,
                "density": self.density, "colour": self.colour, "mlp_view": "fixed" if self.view_dirs is not None
                else ("query" if "mlp" == self.colour else None),
                "bake_resolution": None if self.baked is None else self.baked.resolution,
                "n_coarse": self.render.n_coarse, "n_fine": self.render.n_fine,
                "mask_alpha_threshold": self.render.mask_alpha_threshold, "background": self.background,
                **({} if getattr(self, "pe_alpha", None) is None else {"pe_alpha": self.pe_alpha})}


# the nerfels method's geometry / appearance options (docs/results.md §3.71): module docstring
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


__all__ = ["APPEARANCES", "GEOMETRIES", "NerfelPatches", "ReferenceColourField", "ReferenceColourPatches", "bake_nerfels",
           "nerfel_reference_colours", "patch_pixels", "sphere_bbox", "view_directions"]
