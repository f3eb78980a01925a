"""Baked Nerfels: a radiance field sampled once on a voxel grid, rendered by trilinear lookup.

After a Nerfel's code has been recovered (``nerfels.solve.inversion``) its field no
longer changes, so the joint pose optimisation need not evaluate the MLP every step:
``bake`` evaluates density and colour at the ``G^3`` vertices of a grid over the
sphere's bounding cube ``[-r_s, r_s]^3`` of its canonical frame, and ``render_baked``
renders with the field

    sigma(x), rgb(x) = trilinear interpolation of the grid at x            (x in the ball)

through ``render_nerfels`` itself: the same sphere intersection, stratified and
importance sampling, interval lengths and joint compositing by depth as the MLP
renderer (``volume.py``), with the grid standing in for the decoder.  Trilinear
interpolation (``torch.nn.functional.grid_sample`` on a 5D volume with
``align_corners=True``, so grid vertex ``i`` sits at ``-r + 2 r i / (G - 1)``) is
differentiable with respect to the sample positions, so gradients reach the Nerfel
poses and the rays.  The interpolated quantity is the *activated* density (per metre)
and the colour in ``[0, 1]`` (both stay in range under convex combinations).

Density before or after the activation (``BakeConfig.density``, docs/results.md §3.51).
``"activated"`` (default) stores ``sigma = softplus(s)`` at the vertices and interpolates
it.  Across a surface that rises inside a cell the interpolated ``sigma`` ramps up from
the empty vertex in front, so the ray's opacity builds up nearer the camera than the
MLP's surface: the surface moves toward every camera that looks at it.  ``"raw"`` stores
the decoder's pre-activation ``s`` (recovered exactly from the softplus output,
``s = sigma + log(-expm1(-sigma))`` in float64) and renders ``softplus`` of its
interpolation, which keeps a surface inside a cell where the MLP's raw density crosses
it (DVGO's "post-activation").  It needs a softplus decoder.

View dependence (``BakeConfig.colour``).  A grid stores one colour per vertex, so the
viewing direction is fixed at baking time:

* ``"fixed"`` (default): every vertex is shaded for one direction, the reference
  camera's ray toward the Nerfel's origin (``-view_origin / |view_origin|``; without a
  ``view_origin``, ``[0, 0, -1]``: looking down the canonical ``+z``, which mining
  turns toward the observing cameras).  The joint optimisation renders the Nerfel in a
  query view close to the reference view, so one direction is the simplest defensible
  choice.
* ``"per_voxel"``: every vertex is shaded for the ray from ``view_origin`` (the
  reference camera centre) through that vertex, which reproduces the reference view's
  view-dependent colour exactly at the vertices.

Many Nerfels.  ``BakedGrid`` lays the ``K`` grids side by side along ``x`` in one
``[1, 4, G, G, K G]`` atlas; a sample of Nerfel ``k`` at normalised ``x`` reads atlas
column ``k G + (x + 1) (G - 1) / 2``, which never leaves block ``k`` because samples lie
in the unit ball (coordinates are clamped to ``[-1, 1]`` against rounding).  One
``grid_sample`` call then serves every sample of every Nerfel.

The MLP renderer stays the reference: ``tests/render/test_baked.py`` compares baked
and MLP renders (PSNR) and baked pose gradients with finite differences.

Hybrids (docs/results.md §3.42: which part of the bake loses the pose derivative).
``HybridField`` takes the density from one source and the colour from the other, each
``"baked"`` (the grid's trilinear lookup) or ``"mlp"`` (the decoder at the sample);
the MLP's colour is shaded along each ray's own direction, or with ``view_dirs`` along
one fixed direction per Nerfel (what the bake's ``"fixed"`` mode stores at its
vertices).  ``render_hybrid`` renders with it through ``render_nerfels``; both parts
baked is ``render_baked``, both MLP along the rays is ``render_nerfels`` with the
decoder (``tests/render/test_hybrid.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from nerfels._config import Config
from nerfels.errors import ConfigError
from nerfels.render.decoder import RadianceField
from nerfels.render.volume import RenderConfig, RenderResult, render_nerfels

COLOUR_MODES = ("fixed", "per_voxel")
DENSITY_MODES = ("activated", "raw")


@dataclass(frozen=True)
class BakeConfig(Config):
    """How a Nerfel's field is baked (module docstring).

    Attributes:
        resolution: grid vertices ``G`` per axis over ``[-r_s, r_s]`` (vertex spacing
            ``2 r_s / (G - 1)``: 1.9 cm at 32 and r_s = 0.3 m).
        radius: sphere radius ``r_s`` in metres; must equal the ``RenderConfig.radius``
            used to render.
        colour: ``"fixed"`` or ``"per_voxel"`` view direction (module docstring).
        density: ``"activated"`` (interpolate ``sigma``) or ``"raw"`` (interpolate the
            pre-activation density, then ``softplus``; module docstring).
        fine: shade with the decoder's fine network (the one whose output is the final
            render) when it has two.
        chunk: vertices per decoder call (bounds memory, not the result).
    """

    resolution: int = 32
    radius: float = 0.3
    colour: Literal["fixed", "per_voxel"] = "fixed"
    fine: bool = True
    chunk: int = 65536
    density: Literal["activated", "raw"] = "activated"

    def __post_init__(self) -> None:
        if not (isinstance(self.resolution, int) and self.resolution >= 2):
            raise ConfigError(f"BakeConfig.resolution must be an integer >= 2, got {self.resolution!r}")
        if not self.radius > 0:
            raise ConfigError(f"BakeConfig.radius must be > 0 (metres), got {self.radius!r}")
        if self.colour not in COLOUR_MODES:
            raise ConfigError(f"BakeConfig.colour must be one of {COLOUR_MODES}, got {self.colour!r}")
        if self.density not in DENSITY_MODES:
            raise ConfigError(f"BakeConfig.density must be one of {DENSITY_MODES}, got {self.density!r}")
        if not (isinstance(self.chunk, int) and self.chunk >= 1):
            raise ConfigError(f"BakeConfig.chunk must be an integer >= 1, got {self.chunk!r}")

    # ``"cpu"`` (default): 32^3, fixed direction; ``"fine"``: 48^3, fixed direction.
    PRESETS = {"cpu": {}, "fine": {"resolution": 48}}
    PRESET_KIND = "bake"


@dataclass(frozen=True, eq=False)
class BakedNerfel:
    """One baked Nerfel: ``grid [4, G, G, G]`` = (sigma per metre, r, g, b), indexed ``[c, z, y, x]``;
    with ``density = "raw"`` channel 0 is the pre-activation density (``BakeConfig.density``).

    Vertex ``(i, j, k)`` of the last three axes sits at canonical-frame point
    ``-r + 2 r (k, j, i) / (G - 1)`` (x from the last axis, as ``grid_sample`` reads it).
    """

    grid: Tensor  # [4, G, G, G]
    radius: float
    colour: str = "fixed"
    view_dir: Tensor | None = None  # [3] the fixed direction ("fixed" mode), canonical frame
    density: str = "activated"  # what channel 0 holds: "activated" sigma or the "raw" pre-activation

    def __post_init__(self) -> None:
        if self.density not in DENSITY_MODES:
            raise ValueError(f"BakedNerfel.density must be one of {DENSITY_MODES}, got {self.density!r}")
        g = self.grid
        if g.dim() != 4 or g.shape[0] != 4 or not (g.shape[1] == g.shape[2] == g.shape[3] >= 2):
            raise ValueError(f"BakedNerfel.grid must be [4, G, G, G] with G >= 2, got {tuple(g.shape)}")

    @property
    def resolution(self) -> int:
        return int(self.grid.shape[-1])


@dataclass(frozen=True, eq=False)
class BakedGrid:
    """``K`` baked Nerfels of one resolution as one atlas ``[1, 4, G, G, K G]`` (module docstring)."""

    atlas: Tensor  # [1, 4, G, G, K * G]
    n_nerfels: int
    radius: float
    density: str = "activated"  # BakedNerfel.density of every block

    @property
    def resolution(self) -> int:
        return int(self.atlas.shape[2])

    @staticmethod
    def stack(baked: Sequence[BakedNerfel]) -> "BakedGrid":
        """The atlas of ``baked`` (all of one resolution and radius), Nerfel ``k`` in block ``k``."""
        baked = list(baked)
        if not baked:
            raise ValueError("BakedGrid.stack needs at least one BakedNerfel")
        G, r, dm = baked[0].resolution, baked[0].radius, baked[0].density
        for i, b in enumerate(baked):
            if b.resolution != G or b.radius != r or b.density != dm:
                raise ValueError(f"baked Nerfel {i} has resolution {b.resolution}, radius {b.radius} and density "
                                 f"{b.density!r}; Nerfel 0 has {G}, {r} and {dm!r}: bake them with one BakeConfig")
        return BakedGrid(atlas=torch.cat([b.grid for b in baked], dim=-1)[None], n_nerfels=len(baked), radius=r,
                         density=dm)


def trilinear_spatial_jacobian(atlas: Tensor,  # [1, C, D, H, W]
                               coords: Tensor,  # [N, 3] normalised (x -> W, y -> H, z -> D), align_corners
                               ) -> Tensor:
    """``[N, C, 3]``: the derivative of ``F.grid_sample(atlas, coords, mode="bilinear",
    padding_mode="border", align_corners=True)`` in the normalised coordinates, by hand.

    Per sample: the 8 corner values of its cell (one row gather), their differences
    along each axis interpolated over the other two axes, times ``(size - 1) / 2``; zero
    along an axis where the coordinate is on or outside the border (``grid_sample``'s own
    rule, ``clip_coordinates_set_grad``).  The same arithmetic as ``grid_sample``'s
    backward in another order: equal to float rounding (tests/render/test_baked_jacobian.py).
    """
    C, D, H, W = atlas.shape[1:]
    idx, frac, scale = [], [], []
    for a, size in enumerate((W, H, D)):
        i = ((coords[:, a] + 1) / 2) * (size - 1)  # grid_sample's unnormalisation (align_corners)
        inside = (i > 0) & (i < size - 1)
        i = i.clamp(0, size - 1)
        i0 = i.floor().clamp(0, max(size - 2, 0))  # the cell; at the last vertex the one before it
        idx.append(i0.long())
        frac.append((i - i0)[:, None])  # [N, 1]
        scale.append(inside.to(coords.dtype) * (0.5 * (size - 1)))
    (x0, y0, z0), (fx, fy, fz) = idx, frac
    step = [W * H if D > 1 else 0, W if H > 1 else 0, 1 if W > 1 else 0]  # z, y, x
    offsets = torch.tensor([bz * step[0] + by * step[1] + bx * step[2] for bz in (0, 1) for by in (0, 1)
                            for bx in (0, 1)], device=coords.device)
    rows = ((z0 * H + y0) * W + x0)[:, None] + offsets  # [N, 8] corner rows, (z, y, x) bits
    table = atlas[0].permute(1, 2, 3, 0).reshape(-1, C).contiguous()  # [D H W, C]
    if table.dtype == torch.float32 and C == 4:  # a row is 16 bytes: gather it as one complex128
        V = table.view(torch.complex128).reshape(-1).index_select(0, rows.reshape(-1)).view(torch.float32)
    else:
        V = table.index_select(0, rows.reshape(-1))
    V = V.reshape(-1, 2, 2, 2, C)  # [N, z, y, x, C]

    def lerp(a: Tensor, b: Tensor, t: Tensor) -> Tensor:
        return (1 - t) * a + t * b

    ex = V[:, :, :, 1] - V[:, :, :, 0]  # [N, z, y, C]
    ey = V[:, :, 1] - V[:, :, 0]  # [N, z, x, C]
    ez = V[:, 1] - V[:, 0]  # [N, y, x, C]
    gx = lerp(lerp(ex[:, 0, 0], ex[:, 0, 1], fy), lerp(ex[:, 1, 0], ex[:, 1, 1], fy), fz)  # [N, C]
    gy = lerp(lerp(ey[:, 0, 0], ey[:, 0, 1], fx), lerp(ey[:, 1, 0], ey[:, 1, 1], fx), fz)
    gz = lerp(lerp(ez[:, 0, 0], ez[:, 0, 1], fx), lerp(ez[:, 1, 0], ez[:, 1, 1], fx), fy)
    return torch.stack([gx * scale[0][:, None], gy * scale[1][:, None], gz * scale[2][:, None]], -1)  # [N, C, 3]


class _ReusedBackwardLookup(torch.autograd.Function):
    """``grid_sample`` of a constant atlas (the forward is ``grid_sample`` itself), whose
    backward computes the per-sample spatial Jacobian ``[N, C, 3]`` once
    (``trilinear_spatial_jacobian``) and answers every further backward pass through the
    same graph with one product: the Nerfels' LM Jacobian runs one pass per colour
    channel (``NerfelPatches.predict_with_jacobian``), three through one lookup."""

    @staticmethod
    def forward(ctx, atlas: Tensor, coords: Tensor) -> Tensor:  # atlas [1, C, D, H, W], coords [N, 3]
        out = F.grid_sample(atlas, coords.reshape(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border",
                            align_corners=True)  # [1, C, 1, 1, N]
        ctx.save_for_backward(atlas, coords)
        ctx.jacobian = None
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: Tensor):  # [1, C, 1, 1, N]
        if ctx.jacobian is None:
            atlas, coords = ctx.saved_tensors
            ctx.jacobian = trilinear_spatial_jacobian(atlas, coords)  # [N, C, 3]
        J = ctx.jacobian
        g = grad.reshape(J.shape[1], -1).T.unsqueeze(1)  # [N, 1, C]
        return None, torch.bmm(g, J)[:, 0]  # [N, 3]


class BakedField:
    """The grid as a ``RadianceField``: ``code`` carries the Nerfel's block index.

    ``render_nerfels`` hands each (ray, Nerfel) pair the row of ``codes`` of its Nerfel;
    ``render_baked`` passes ``codes = [[0], [1], ..., [K - 1]]``, so the "code" a sample
    receives is the index of its block in the atlas (exact in float for K < 2^24).
    The direction is ignored: colour was fixed at baking time.  The density is the
    lookup clamped at 0 (``"activated"`` grids) or ``softplus`` of it (``"raw"``).
    """

    def __init__(self, grid: BakedGrid, reuse_backward: bool = False):
        self.grid = grid
        self.reuse_backward = bool(reuse_backward)

    def __call__(self, x: Tensor,  # [P, S, 3] normalised canonical points (the unit ball)
                 d: Tensor,  # [P, 1, 3] unused
                 code: Tensor,  # [P, 1, 1] float block index
                 *, fine: bool = False, density_noise: Tensor | None = None) -> tuple[Tensor, Tensor]:
        if density_noise is not None:
            raise ValueError("a baked field has no raw density to perturb: render it with train=False")
        G, K = self.grid.resolution, self.grid.n_nerfels
        atlas = self.grid.atlas if self.grid.atlas.dtype == x.dtype else self.grid.atlas.to(x.dtype)
        xc = x.clamp(-1.0, 1.0)
        # Atlas column of block k: k G + (x + 1) (G - 1) / 2, normalised with align_corners.
        col = code[..., 0].to(x.dtype) * G + (xc[..., 0] + 1) * (0.5 * (G - 1))
        X = col * (2.0 / (K * G - 1)) - 1.0
        coords = torch.stack([X, xc[..., 1], xc[..., 2]], -1)  # [P, S, 3]
        shape = coords.shape[:-1]
        if self.reuse_backward and not atlas.requires_grad and coords.requires_grad:
            out = _ReusedBackwardLookup.apply(atlas, coords.reshape(-1, 3))  # [1, 4, 1, 1, P * S]
        else:
            out = F.grid_sample(atlas, coords.reshape(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border",
                                align_corners=True)  # [1, 4, 1, 1, P * S]
        out = out.reshape(4, -1).T.reshape(*shape, 4)
        if self.grid.density == "raw":
            return F.softplus(out[..., 0]), out[..., 1:]
        return out[..., 0].clamp_min(0.0), out[..., 1:]


PARTS = ("baked", "mlp")  # where HybridField takes a quantity from


def check_parts(who: str, density: str, colour: str, *, has_grid: bool, has_decoder: bool, grid_name: str,
                n: int, view_dirs: Tensor | None) -> None:
    """A hybrid's choice, checked once for ``HybridField`` and ``NerfelPatches``: each part
    one of :data:`PARTS`, the grid (``grid_name``) there for a baked part, the decoder for
    an MLP part, ``view_dirs`` ``[n, 3]`` or None; one line naming ``who``."""
    for name, v in (("density", density), ("colour", colour)):
        if v not in PARTS:
            raise ConfigError(f"{who}: {name} must be one of {', '.join(PARTS)}, got {v!r}")
    if "baked" in (density, colour) and not has_grid:
        raise ValueError(f"{who}: a baked density or colour needs the {grid_name}")
    if "mlp" in (density, colour) and not has_decoder:
        raise ValueError(f"{who}: an MLP density or colour needs the decoder")
    if view_dirs is not None and tuple(view_dirs.shape) != (n, 3):
        raise ValueError(f"{who}: view_dirs must be [{n}, 3], got {tuple(view_dirs.shape)}")


class HybridField:
    """Density from ``density`` and colour from ``colour`` (each ``"baked"`` or ``"mlp"``;
    module docstring), as a ``RadianceField`` whose ``code`` is the Nerfel's block index
    (as ``BakedField``'s): the decoder is given row ``k`` of ``latents`` (a textured
    decoder's latents: the code, and its texture by lookup, never copied per sample).

    ``view_dirs [K, 3]``: unit directions in each Nerfel's canonical frame along which
    the MLP colour is shaded (one per Nerfel); None: each ray's own direction.
    """

    def __init__(self, decoder: RadianceField | None, grid: BakedGrid | None,
                 latents: Tensor,  # [K, d] the codes (or latents) the decoder takes, Nerfel k in row k
                 *, density: str = "baked", colour: str = "mlp", view_dirs: Tensor | None = None,
                 reuse_backward: bool = False):
        check_parts("HybridField", density, colour, has_grid=grid is not None, has_decoder=decoder is not None,
                    grid_name="baked grid", n=latents.shape[0], view_dirs=view_dirs)
        if grid is not None and grid.n_nerfels != latents.shape[0]:
            raise ValueError(f"HybridField: the grid holds {grid.n_nerfels} Nerfels, latents {latents.shape[0]}")
        self.decoder, self.density, self.colour = decoder, density, colour
        self.baked = None if grid is None else BakedField(grid, reuse_backward)
        self.view_dirs = view_dirs
        cfg = getattr(decoder, "config", None)
        code_dim = getattr(cfg, "code_dim", None)
        self.textures = None
        self.codes = latents
        if getattr(cfg, "texture_res", 0) and latents.shape[-1] > code_dim:
            from nerfels.render.texture import split_table

            self.codes, self.textures = split_table(latents, code_dim)

    def __call__(self, x: Tensor,  # [P, S, 3] normalised canonical points
                 d: Tensor,  # [P, 1, 3] unit ray directions in the canonical frame
                 code: Tensor,  # [P, 1, 1] float block index
                 *, fine: bool = False, density_noise: Tensor | None = None) -> tuple[Tensor, Tensor]:
        if density_noise is not None:
            raise ValueError("a hybrid field is rendered with train=False")
        sigma = rgb = None
        if "baked" in (self.density, self.colour):
            sigma, rgb = self.baked(x, d, code)
            sigma = sigma if self.density == "baked" else None
            rgb = rgb if self.colour == "baked" else None
        if sigma is None or rgb is None:
            idx = code[..., 0].round().long()  # [P, 1]
            dirs = d if self.view_dirs is None else self.view_dirs[idx].to(x.dtype)  # [P, 1, 3]
            extra = {}
            if self.textures is not None:
                from nerfels.render.texture import TextureLookup

                extra["texture"] = TextureLookup(table=self.textures, index=idx)
            sm, cm = self.decoder(x, dirs, self.codes[idx].to(x.dtype), fine=fine, **extra)
            sigma = sm if sigma is None else sigma
            rgb = cm if rgb is None else rgb
        return sigma, rgb


def render_hybrid(decoder: RadianceField | None, baked: BakedGrid | None,
                  latents: Tensor,  # [K, d]
                  T_nerfel_cam: Tensor,  # [K, 4, 4]
                  rays_o: Tensor, rays_d: Tensor,  # [..., 3]
                  config: RenderConfig, *, density: str = "baked", colour: str = "mlp",
                  view_dirs: Tensor | None = None, reuse_backward: bool = False) -> RenderResult:
    """Render ``K`` Nerfels with a ``HybridField`` (module docstring), as ``render_baked``."""
    if baked is not None and abs(config.radius - baked.radius) > 1e-12:
        raise ConfigError(f"RenderConfig.radius is {config.radius} but the Nerfels were baked with radius "
                          f"{baked.radius}")
    field = HybridField(decoder, baked, latents, density=density, colour=colour, view_dirs=view_dirs,
                        reuse_backward=reuse_backward)
    index = torch.arange(latents.shape[0], dtype=rays_o.dtype, device=rays_o.device)[:, None]  # [K, 1]
    return render_nerfels(field, index, T_nerfel_cam, rays_o, rays_d, config, train=False)


def grid_points(resolution: int, radius: float, dtype=torch.float32,
                device: torch.device | str | None = None) -> Tensor:
    """Canonical-frame vertices ``[G, G, G, 3]`` indexed ``[z, y, x]`` (``BakedNerfel``'s layout)."""
    s = torch.linspace(-radius, radius, resolution, dtype=dtype, device=device)
    z, y, x = torch.meshgrid(s, s, s, indexing="ij")
    return torch.stack([x, y, z], -1)


def ball_vertices(resolution: int, device: torch.device | str | None = None) -> Tensor:
    """``[G, G, G]`` bool (``[z, y, x]``): the grid vertices that trilinear interpolation at a
    point of the unit ball can read, i.e. the corners of the cells that meet the ball.

    A cell meets the ball when its nearest point to the origin lies within it (a relative
    1e-6 of slack for samples rounded onto the sphere); a vertex is read when one of the up to 8
    cells around it does.  At ``G = 32`` that is 62% of the vertices: ``bake`` evaluates
    the decoder there only and leaves the others 0, which no sample in the ball weighs.
    """
    G = int(resolution)
    v = torch.linspace(-1.0, 1.0, G, dtype=torch.float64)
    lo, hi = v[:-1], v[1:]
    near = torch.where((lo <= 0) & (hi >= 0), torch.zeros_like(lo), torch.minimum(lo.abs(), hi.abs())) ** 2
    cells = (near[:, None, None] + near[None, :, None] + near[None, None, :]) <= (1.0 + 1e-6) ** 2  # [G-1]^3
    read = torch.zeros(G, G, G, dtype=torch.bool)
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                read[dz:dz + G - 1, dy:dy + G - 1, dx:dx + G - 1] |= cells
    return read.to(device) if device is not None else read


@torch.no_grad()
def bake(decoder: RadianceField,
         code: Tensor,  # [d_c]
         config: BakeConfig | None = None, *,
         view_origin: Tensor | None = None,  # [3] reference camera centre in the canonical frame
         ) -> BakedNerfel:
    """Evaluate ``decoder`` with ``code`` on the grid (module docstring for the colour modes).

    ``view_origin`` is the reference camera centre in the Nerfel's canonical frame (the
    translation of ``T_nerfel_cam``); ``"per_voxel"`` needs it, ``"fixed"`` uses it for
    its direction when given.
    """
    config = config or BakeConfig()
    if code.dim() != 1:
        raise ValueError(f"code must be [d_c] (one Nerfel), got {tuple(code.shape)}")
    if config.density == "raw":
        act = getattr(getattr(decoder, "config", None), "density_activation", None)
        if act != "softplus":
            raise ConfigError(f"BakeConfig.density = 'raw' recovers the pre-activation density from a softplus "
                              f"decoder; this decoder's density_activation is {act!r}")
    G, r = config.resolution, config.radius
    dtype, device = code.dtype, code.device
    pts = grid_points(G, r, dtype, device).reshape(-1, 3)  # [G^3, 3]
    view_dir = None
    if config.colour == "per_voxel":
        if view_origin is None:
            raise ValueError("BakeConfig.colour = 'per_voxel' needs view_origin (the camera centre in the "
                             "Nerfel frame)")
        dirs = pts - view_origin.to(dtype=dtype, device=device)
        dirs = dirs / torch.linalg.vector_norm(dirs, dim=-1, keepdim=True).clamp_min(1e-9)
    else:
        if view_origin is not None:
            o = view_origin.to(dtype=dtype, device=device)
            if float(torch.linalg.vector_norm(o)) <= 1e-9:
                raise ValueError("view_origin is the Nerfel origin: no direction toward it")
            view_dir = -o / torch.linalg.vector_norm(o)
        else:
            view_dir = torch.tensor([0.0, 0.0, -1.0], dtype=dtype, device=device)
        dirs = view_dir.expand_as(pts)
    # Only the vertices a sample in the ball can read (``ball_vertices``); the rest stay 0.
    read = ball_vertices(G, device).reshape(-1)
    pts, dirs = pts[read], dirs[read]
    was_training = getattr(decoder, "training", False)
    if hasattr(decoder, "eval"):
        decoder.eval()
    try:
        sigma, rgb = [], []
        for s in range(0, pts.shape[0], config.chunk):
            sg, c = decoder(pts[s:s + config.chunk] / r, dirs[s:s + config.chunk], code, fine=config.fine)
            sigma.append(sg)
            rgb.append(c)
    finally:
        if was_training:
            decoder.train()
    sigma = torch.cat(sigma)
    if config.density == "raw":  # softplus^-1, exact in float64 (sigma >= 1e-30: s >= -69, softplus(s) ~ 0)
        s64 = sigma.double().clamp_min(1e-30)
        sigma = (s64 + torch.log(-torch.expm1(-s64))).to(sigma.dtype)
    inside = torch.cat([sigma[:, None], torch.cat(rgb)], -1)  # [n read, 4]
    values = inside.new_zeros(G ** 3, 4)
    values[read] = inside  # [G^3, 4]
    grid = values.T.reshape(4, G, G, G).contiguous()
    return BakedNerfel(grid=grid, radius=r, colour=config.colour, view_dir=view_dir, density=config.density)


def render_baked(baked: BakedGrid | Sequence[BakedNerfel],
                 T_nerfel_cam: Tensor,  # [K, 4, 4] maps ray-frame points into each Nerfel's frame
                 rays_o: Tensor,  # [..., 3] in the camera (or any common) frame
                 rays_d: Tensor,  # [..., 3] same frame, any non-zero length
                 config: RenderConfig, *, reuse_backward: bool = False) -> RenderResult:
    """Render ``K`` baked Nerfels into the rays, as ``render_nerfels`` renders decoders.

    Same outputs (``RenderResult`` of ``RenderOutput``s, premultiplied colour, joint
    compositing by depth) and differentiable with respect to ``T_nerfel_cam`` and the
    rays; not with respect to the grid's contents' codes (they are baked).  Pass a
    ``BakedGrid`` (built once with ``BakedGrid.stack``) inside an optimisation loop.
    ``reuse_backward``: the lookups' backward computes each sample's spatial Jacobian once
    and answers every further backward pass through the same graph from it
    (``_ReusedBackwardLookup``: the same forward values, the gradients equal to rounding).
    """
    grid = baked if isinstance(baked, BakedGrid) else BakedGrid.stack(baked)
    if T_nerfel_cam.shape != (grid.n_nerfels, 4, 4):
        raise ValueError(f"T_nerfel_cam must be [{grid.n_nerfels}, 4, 4] (one pose per baked Nerfel), got "
                         f"{tuple(T_nerfel_cam.shape)}")
    if abs(config.radius - grid.radius) > 1e-12:
        raise ConfigError(f"RenderConfig.radius is {config.radius} but the Nerfels were baked with radius "
                          f"{grid.radius}")
    index = torch.arange(grid.n_nerfels, dtype=rays_o.dtype, device=rays_o.device)[:, None]  # [K, 1]
    return render_nerfels(BakedField(grid, reuse_backward), index, T_nerfel_cam, rays_o, rays_d, config,
                          train=False)


__all__ = ["COLOUR_MODES", "DENSITY_MODES", "PARTS", "check_parts", "BakeConfig", "BakedNerfel", "BakedGrid", "BakedField",
           "HybridField", "grid_points", "bake", "render_baked", "render_hybrid"]
