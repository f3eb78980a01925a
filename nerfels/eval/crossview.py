"""Cross-view PSNR: the test-time quality of a Nerfel model, the quantity the photometric
term of the pose refinement sees.

For a pair of *held-out* crops ``(A, B)`` of the same mined Nerfel (views no training
step saw), the Nerfel is inverted from ``A`` alone -- code, canonical pose and, for a
textured decoder, its texture (``nerfels.solve.inversion.invert_nerfel``) -- and
rendered into ``B``'s crop camera through the ground-truth relative pose ``T_B_A``
(``inv(T_nerfel_cam[B]) T_nerfel_cam[A]``).  Two predictions of ``B`` from the same
reference crop ``A`` are scored beside it:

* **planar**: ``A`` warped into ``B`` by the homography of the fronto-parallel plane
  through the Nerfel origin (``validate.planar_prediction``, the paper's planar patch);
* **splat**: ``A``'s in-sphere pixels back-projected with ``A``'s depth and splatted into
  ``B`` (``nerfels.solve.splat.splat_reference``, the ``simulated`` method's renderer):
  exact geometry, the reference texture -- what a perfect Nerfel would give.  Its
  footprint is set for crop pixels (``SPLAT``: sigma_scale = sigma_min_px = 0.3): with
  the ``simulated`` method's full-image defaults (0.5, 0.5) a crop splatted into its own
  view scores 18.2 dB on HoloLens' first 20 held-out crops, with these 27.4 dB, with
  (0.1, 0.2) 42.2 dB but holes at any other view.

Scores are masked as ``validate``'s (``B``'s in-sphere pixels), pooled per bin of the
baseline angle between the two viewing directions (``BINS``, degrees).  Pairs are drawn
per bin (at most ``per_bin``, seeded), so the narrow bins, which dominate the held-out
pairs, do not take the whole budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from nerfels.train.validate import planar_prediction, psnr_from_mse, view_directions

BINS = ("0-5", "5-10", "10-20", "20-40", "40+")
SPLAT = {"sigma_scale": 0.3, "sigma_min_px": 0.3}  # the splat's footprint at crop scale (module docstring)
BIN_EDGES_DEG = (0.0, 5.0, 10.0, 20.0, 40.0, 180.0)


def bin_of(angle_deg: float) -> int:
    """Index into ``BINS`` of a baseline angle (``(lo, hi]``, 0 in the first bin)."""
    for i, hi in enumerate(BIN_EDGES_DEG[1:]):
        if angle_deg <= hi:
            return i
    return len(BINS) - 1


def held_out_pairs(mined, per_bin: int, seed: int = 0, targets: str = "held-out",
                   take: int | None = None) -> list[tuple[int, int, float]]:
    """Ordered pairs ``(A, B, angle)`` of distinct crops of one Nerfel, ``A`` held out and
    ``B`` held out too (``targets="held-out"``, the metric) or any crop of that Nerfel
    (``"any"``: training views as targets too, which the cone split needs for baselines
    past 20 degrees; the decoder has seen those pixels in training), at most ``per_bin``
    per baseline bin (a seeded draw), sorted by angle.

    ``take``: only the first ``take`` of each bin's ``per_bin`` in a fixed order (a report
    cut to fit a budget, ``nerfels train --report-minutes``): nested in ``take``, and the
    full draw for ``take >= per_bin``, so a cut scores a subset of the full report."""
    if targets not in ("held-out", "any"):
        raise ValueError(f"targets must be 'held-out' or 'any', got {targets!r}")
    val = np.flatnonzero(np.asarray(mined.is_val))
    dirs = view_directions(mined.T_nerfel_cam)
    by_bin: list[list[tuple[int, int, float]]] = [[] for _ in BINS]
    nerfel = np.asarray(mined.nerfel_index)
    every = np.arange(len(nerfel))
    for n in np.unique(nerfel[val]):
        rows = val[nerfel[val] == n]
        dsts = rows if targets == "held-out" else every[nerfel == n]
        for a in rows:
            for b in dsts:
                if a != b:
                    ang = math.degrees(math.acos(float(np.clip(dirs[a] @ dirs[b], -1.0, 1.0))))
                    by_bin[bin_of(ang)].append((int(a), int(b), ang))
    rng = np.random.default_rng(seed)
    out = []
    for k, pairs in enumerate(by_bin):
        if len(pairs) > per_bin:
            pairs = [pairs[i] for i in np.sort(rng.choice(len(pairs), size=per_bin, replace=False))]
        if take is not None and take < len(pairs):
            # a separate generator: the per-bin draws above stay those of the full report
            keep = np.random.default_rng([seed, k]).permutation(len(pairs))[:max(int(take), 0)]
            pairs = [pairs[i] for i in np.sort(keep)]
        out.extend(pairs)
    return sorted(out, key=lambda p: p[2])


def crop_of(mined, row: int):
    """The ``ReferenceCrop`` of mined crop ``row`` (the Nerfel origin as the sphere centre)."""
    from nerfels.solve.inversion import crop_from_arrays

    center = np.linalg.inv(np.asarray(mined.T_nerfel_cam[row], np.float64))[:3, 3]
    return crop_from_arrays(mined.rgb[row], mined.depth[row], mined.mask[row], mined.K_crop[row], center,
                            float(mined.radius))


def splat_prediction(mined, ref_row: int, dst_row: int, background: float) -> np.ndarray:
    """``[S, S, 3]`` crop ``ref_row``'s in-sphere pixels splatted into crop ``dst_row``
    (exact depth, the ``simulated`` renderer's blending), ``background`` where uncovered."""
    from nerfels.render.crops import crop_surface_points
    from nerfels.solve.splat import SplatConfig, splat_reference

    S = mined.crop_size
    cfg = SplatConfig(**SPLAT)
    pts, m = crop_surface_points(mined.depth[ref_row], mined.mask[ref_row], mined.K_crop[ref_row])
    out = np.full((S, S, 3), background, np.float64)
    if not m.any():
        return out
    z = pts[:, 2]
    fa = np.asarray(mined.K_crop[ref_row], np.float64)
    fb = np.asarray(mined.K_crop[dst_row], np.float64)
    T_b_a = np.linalg.inv(np.asarray(mined.T_nerfel_cam[dst_row], np.float64)) @ np.asarray(mined.T_nerfel_cam[ref_row], np.float64)
    pb = pts @ T_b_a[:3, :3].T + T_b_a[:3, 3]
    ok = pb[:, 2] > 1e-6
    zb = np.where(ok, pb[:, 2], 1.0)
    uv = np.stack([fb[0] * pb[:, 0] / zb + fb[2], fb[1] * pb[:, 1] / zb + fb[3]], -1)
    area = (z * fb[0] / (fa[0] * zb)) ** 2  # one reference pixel, in destination pixels
    sigma2 = cfg.sigma_scale ** 2 * area + cfg.sigma_min_px ** 2
    col = np.asarray(mined.rgb[ref_row], np.float64)[m] / 255.0
    gv, gu = np.meshgrid(np.arange(S, dtype=np.float64), np.arange(S, dtype=np.float64), indexing="ij")
    pix = torch.as_tensor(np.stack([gu, gv], -1).reshape(1, -1, 2))
    t = lambda a: torch.as_tensor(a)[None]  # noqa: E731
    rgb, alpha = splat_reference(pix, t(uv), t(zb), t(col), t(sigma2), t(area / (2 * math.pi * sigma2)), t(ok),
                                 cfg.tau)
    a = alpha[0].clamp(0, 1).numpy()[:, None]
    return (rgb[0].numpy() * a + (1 - a) * background).reshape(S, S, 3)


@dataclass(frozen=True)
class CrossViewReport:
    """Pooled masked PSNRs per bin (``None`` where a bin is empty) and per-pair errors."""

    n: list[int]
    nerfel: list[float | None]
    planar: list[float | None]
    splat: list[float | None]
    pairs: list[dict]
    seconds: float

    def to_dict(self) -> dict:
        return {"bins": list(BINS), "n": self.n, "nerfel": self.nerfel, "planar": self.planar, "splat": self.splat,
                "region": "masked (the destination crop's pixels whose depth lies in the sphere)",
                "seconds": round(self.seconds, 2), "pairs": self.pairs}

    def table(self) -> str:
        """A text table: one row per bin."""
        def f(x):
            return "   -  " if x is None else f"{x:6.2f}"

        lines = ["cross-view PSNR (dB, masked; inverted from one held-out view, rendered at another)",
                 "  baseline   n   nerfel  planar   splat"]
        for i, b in enumerate(BINS):
            lines.append(f"  {b:>8} {self.n[i]:3d}  {f(self.nerfel[i])}  {f(self.planar[i])}  {f(self.splat[i])}")
        return "\n".join(lines)


def cross_view_psnr(model, mined, *, per_bin: int = 12, inversion: Any = None, seed: int = 0,
                    progress: bool = False, keep_images: bool = False,
                    targets: str = "held-out", take: int | None = None) -> tuple[CrossViewReport, list]:
    """The module docstring's metric for ``model`` (a ``NerfelModel``) on ``mined``'s held-out
    crops (``targets``, ``take``: see ``held_out_pairs``).  Returns the report and, with
    ``keep_images``, per pair ``(observed, nerfel, planar, splat, mask)`` images for
    strips (else an empty list)."""
    import time

    from nerfels.progress import progress as progress_bar

    from nerfels.solve.inversion import InversionConfig, invert_nerfel
    from nerfels.train.autodecoder import render_crops

    t0 = time.perf_counter()
    inv_cfg = inversion or InversionConfig.preset("depth", crop_size=mined.crop_size)
    b = float(model.config.background)
    S = mined.crop_size
    pairs = held_out_pairs(mined, per_bin, seed, targets, take=take)
    sq = {k: np.zeros(len(BINS)) for k in ("nerfel", "planar", "splat")}
    npx = np.zeros(len(BINS))
    n = [0] * len(BINS)
    rows, images = [], []
    T_world_cam = mined.T_world_cam
    for a, bb, ang in progress_bar(pairs, desc="cross-view", unit="pair", disable=not progress):
        crop = crop_of(mined, a)
        up = torch.as_tensor(np.asarray(T_world_cam[a], np.float64)[:3, :3].T[:, 1].copy())
        try:
            # the training codes: a config's mean-code start (code_init="mean") needs them
            res = invert_nerfel(model.decoder, crop, inv_cfg.replace(seed=seed + a), model.render_config,
                                train_codes=model.codes, background=b, up_cam=up)
        except ValueError:  # a crop without usable pixels
            continue
        T_b_a = np.linalg.inv(np.asarray(mined.T_nerfel_cam[bb], np.float64)) @ np.asarray(mined.T_nerfel_cam[a], np.float64)
        T_nerfel_camb = np.linalg.inv(T_b_a @ res.T_cam_nerfel.numpy())
        rgb, alpha, _ = render_crops(model.decoder, res.latent[None], mined.K_crop[bb][None], T_nerfel_camb[None],
                                     np.zeros(1, np.int64), S, model.render_config)
        pred = (rgb[0] + (1 - alpha[0][..., None]) * b).numpy().astype(np.float64)
        planar = planar_prediction(mined, int(bb), int(a), b)[0].astype(np.float64)
        splat = splat_prediction(mined, int(a), int(bb), b)
        target = np.asarray(mined.rgb[bb], np.float64) / 255.0
        mask = np.asarray(mined.mask[bb], bool)
        if not mask.any():
            continue
        k = bin_of(ang)
        errs = {name: float(((img - target) ** 2)[mask].sum() / 3) for name, img in
                (("nerfel", pred), ("planar", planar), ("splat", splat))}
        for name, e in errs.items():
            sq[name][k] += e
        npx[k] += mask.sum()
        n[k] += 1
        rows.append({"ref": a, "dst": bb, "angle_deg": round(ang, 3), "n_masked": int(mask.sum()),
                     **{f"{name}_mse": e / mask.sum() for name, e in errs.items()}})
        if keep_images:
            images.append((ang, target, pred, planar, splat, mask))

    def psnrs(name):
        return [psnr_from_mse(sq[name][i] / npx[i]) if n[i] else None for i in range(len(BINS))]

    rep = CrossViewReport(n=n, nerfel=psnrs("nerfel"), planar=psnrs("planar"), splat=psnrs("splat"), pairs=rows,
                          seconds=time.perf_counter() - t0)
    return rep, images


def cross_view_strip(images: list, per_bin: int = 2, scale: int = 3) -> np.ndarray:
    """``uint8`` picture: up to ``per_bin`` pairs of each bin, one row each,
    ``observed | Nerfel | planar | splat`` (pixels outside the mask dimmed), narrow first."""
    picked = []
    for i in range(len(BINS)):
        in_bin = [im for im in images if bin_of(im[0]) == i]
        picked.extend(in_bin[:per_bin])
    if not picked:
        return np.full((8, 8, 3), 255, np.uint8)
    S = picked[0][1].shape[0]
    cell = S * scale + 2
    out = np.full((len(picked) * cell, 4 * cell, 3), 255, np.uint8)
    for r, (_, target, pred, planar, splat, mask) in enumerate(picked):
        dim = np.where(mask[..., None], 1.0, 0.25)
        for j, img in enumerate((target, pred, planar, splat)):
            big = np.repeat(np.repeat(np.clip(img * dim, 0, 1), scale, 0), scale, 1)
            out[r * cell + 1:r * cell + 1 + S * scale, j * cell + 1:j * cell + 1 + S * scale] = \
                (255 * big + 0.5).astype(np.uint8)
    return out


__all__ = ["BINS", "BIN_EDGES_DEG", "bin_of", "held_out_pairs", "crop_of", "splat_prediction", "CrossViewReport",
           "cross_view_psnr", "cross_view_strip"]
