"""Other frames of a Nerfel's sphere, for an inversion fitted to several views (docs/results.md §3.83).

The ``nerfels`` method inverts each selected Nerfel from its reference crop alone.  With the
option ``inversion_views=K`` (K > 1) each Nerfel is fitted to its crop in the reference
*and* in up to ``K - 1`` other frames of the dataset (``inversion_views_dataset``) that see
its centre, with those frames' poses and depth from the dataset's files (the training's
crops were placed the same way: ``nerfels mine``).  Which frames:

1. **Candidates** (``candidate_frames``): every frame of the sequence but the reference,
   **the query**, and every frame within ``exclude`` positions of the query in the
   sequence (``inversion_views_exclude``, default 4: a view that nearly repeats the query
   would hand the solve the query's own appearance and that frame's file pose; holo-22's
   pairs lie 2--8 positions apart, so 4 keeps out every frame nearer the query than a
   typical reference).  ``choose_views`` refuses a candidate list holding the query.
2. **Geometry** (poses only, no image read): the centre in front of the frame's camera
   (``z > 1.05 r_s``: the whole sphere, as a crop needs), projecting inside its image,
   and seen within ``max_deg`` (30 degrees) of the reference's viewing direction at the
   centre (wider views see another side of the surface and more occlusion).
3. **Spread**: greedily the candidate whose viewing direction at the centre is farthest
   from every direction chosen so far (the reference's first), at least ``min_deg`` (3
   degrees) from each (a near copy of a chosen view adds little); the sequence order
   breaks ties.
4. **Visibility** (that frame's depth, read only for the frames step 3 offers):
   ``nerfels.methods.known.visible_nerfels``'s test, as ``nerfels-known`` asks of the
   reference: the frame's depth at the centre's pixel valid and within ``depth_tol``
   (0.1 m) of the centre's z, and at least half of the sphere's footprint not behind a
   nearer surface.  A frame failing it is dropped and step 3 goes on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from nerfels._config import Config, check_fields
from nerfels.errors import ConfigError


@dataclass(frozen=True)
class ViewConfig(Config):
    """How a Nerfel's other views are chosen (module docstring).

    Attributes:
        views: ``K``, the views per Nerfel, the reference's included (1: the reference alone).
        exclude: frames within this many sequence positions of the query are never used.
        max_deg: the widest angle at the centre between a view's and the reference's rays.
        min_deg: the narrowest angle between two chosen views' rays at the centre.
        depth_tol: metres, the visibility test's depth tolerance.
        share: the visibility test's share of the footprint not behind a nearer surface.
    """

    views: int = 1
    exclude: int = 4
    max_deg: float = 30.0
    min_deg: float = 3.0
    depth_tol: float = 0.1
    share: float = 0.5

    def __post_init__(self) -> None:
        def is_int(v, lo):
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo

        check_fields(self, [
            ("views", is_int(self.views, 1) and self.views <= 16, "an integer in [1, 16]"),
            ("exclude", is_int(self.exclude, 0), "an integer >= 0 (sequence positions)"),
            ("max_deg", 0 < self.max_deg <= 90, "in (0, 90] degrees"),
            ("min_deg", 0 <= self.min_deg < self.max_deg, "in [0, max_deg) degrees"),
            ("depth_tol", math.isfinite(self.depth_tol) and self.depth_tol > 0, "> 0 (metres)"),
            ("share", 0 <= self.share <= 1, "in [0, 1]"),
        ])


def candidate_frames(names: Sequence[str], ref: str, query: str, exclude: int) -> list[str]:
    """The frames of ``names`` (a sequence's, in order) a Nerfel's other views may come
    from: all but ``ref``, ``query`` and the frames within ``exclude`` positions of
    ``query`` (module docstring, step 1).  ValueError when ``ref`` or ``query`` is not in
    ``names``."""
    names = list(names)
    for what, name in (("reference", ref), ("query", query)):
        if name not in names:
            raise ValueError(f"the {what} frame {name!r} is not in the sequence the views come from")
    q = names.index(query)
    return [n for i, n in enumerate(names) if n != ref and n != query and abs(i - q) > exclude]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # [..., 3] unit, [..., 3] unit -> [...]
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def choose_views(centre_world: np.ndarray,  # [3] the Nerfel's centre in the world
                 T_world_ref: np.ndarray,  # [4, 4]
                 candidates: Sequence[str],
                 poses: dict[str, np.ndarray],  # name -> [4, 4] T_world_cam (the file poses)
                 K: np.ndarray,  # [3, 3] the frames' intrinsics
                 width: int, height: int, radius: float, config: ViewConfig, query: str,
                 depth_of: Callable[[str], np.ndarray],  # name -> [H, W] metres, 0 = invalid
                 ) -> list[str]:
    """Up to ``config.views - 1`` frames of ``candidates`` that see the centre (module
    docstring, steps 2--4), in the order chosen.  **ValueError** when ``query`` is among
    the candidates: a Nerfel is never fitted to the query frame."""
    from nerfels.geometry.numpy_ops import invert_pose
    from nerfels.methods.known import visible_nerfels

    if query in candidates:
        raise ValueError(f"the query frame {query!r} is among the candidate views: refused (a Nerfel is never "
                         f"fitted to the frame whose pose is being solved)")
    want = int(config.views) - 1
    if want <= 0 or not len(candidates):
        return []
    c = np.asarray(centre_world, np.float64).reshape(3)
    T = np.stack([np.asarray(poses[n], np.float64) for n in candidates])  # [M, 4, 4]
    c_cam = (invert_pose(T) @ np.append(c, 1.0))[:, :3]  # [M, 3] the centre in each candidate camera
    z = c_cam[:, 2]
    front = z > 1.05 * radius
    zs = np.where(front, z, 1.0)
    uv = c_cam[:, :2] / zs[:, None] * np.diag(K)[:2] + K[:2, 2]
    inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] < width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < height - 0.5)
    dirs = T[:, :3, 3] - c
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    d_ref = np.asarray(T_world_ref, np.float64)[:3, 3] - c
    d_ref /= np.linalg.norm(d_ref)
    ok = inside & (_angle_deg(dirs, d_ref[None]) <= config.max_deg)
    chosen_dirs, out = [d_ref], []
    left = list(np.flatnonzero(ok))
    T_cn = np.eye(4)
    T_cn[:3, 3] = c
    while left and len(out) < want:
        far = np.array([_angle_deg(dirs[j][None], np.stack(chosen_dirs)).min() for j in left])  # [L]
        k = int(np.argmax(far))  # the first of the farthest: the sequence order breaks ties
        if far[k] < config.min_deg:
            break
        j = left.pop(k)
        vis = visible_nerfels(T_cn[None], T[j], K, depth_of(candidates[j]), radius, config.depth_tol, config.share)
        if len(vis.index):
            out.append(candidates[j])
            chosen_dirs.append(dirs[j])
    return out


class ViewSource:
    """Other views of the selected Nerfels for ``invert_keypoints(..., views=...)``: the
    frames of ``dataset`` (a path, opened once) chosen by ``choose_views``, their crops cut
    as the reference's (``reference_crop`` around the centre's projection) and stacked with
    it (``stack_views``).  ``used`` keeps, per keypoint, the frames each Nerfel was fitted to
    (the reference first)."""

    def __init__(self, dataset: str, config: ViewConfig):
        from nerfels.data.collection import open_dataset

        if not str(dataset):
            raise ConfigError("nerfels option 'inversion_views' > 1 needs 'inversion_views_dataset': the dataset "
                              "the other views come from (the sequence being evaluated)")
        seq = open_dataset(dataset)
        if not hasattr(seq, "poses"):
            raise ConfigError(f"nerfels option 'inversion_views_dataset': {dataset!r} is a collection of scenes; "
                              f"name one sequence")
        self.seq, self.config = seq, config
        self.poses = {n: np.asarray(seq.poses[i], np.float64) for i, n in enumerate(seq.names)}

    def bind(self, ref, query, camera, crop_size: int, radius: float, antialias: bool) -> "BoundViews":
        """The callable ``invert_keypoints`` takes for the pair ``(ref, query)`` (``Frame``s)."""
        return BoundViews(self, ref, query, camera, int(crop_size), float(radius), bool(antialias))


@dataclass(eq=False)
class BoundViews:
    """``ViewSource.bind``'s callable: ``(i, crop) -> stacked crop``; ``used[i]`` the frames."""

    source: ViewSource
    ref: Any
    query: Any
    camera: Any
    crop_size: int
    radius: float
    antialias: bool

    def __post_init__(self) -> None:
        self.used: dict[int, list[str]] = {}
        self.candidates = candidate_frames(self.source.seq.names, self.ref.name, self.query.name,
                                           self.source.config.exclude)
        self.T_world_ref = np.asarray(self.ref.T_world_cam, np.float64)

    def __call__(self, i: int, crop):
        from nerfels.geometry import PinholeCamera
        from nerfels.geometry.numpy_ops import invert_pose
        from nerfels.solve.inversion import reference_crop, stack_views

        seq, cfg = self.source.seq, self.source.config
        c_ref = crop.center_cam.double().numpy()
        c_w = self.T_world_ref[:3, :3] @ c_ref + self.T_world_ref[:3, 3]
        names = choose_views(c_w, self.T_world_ref, self.candidates, self.source.poses, seq.K, seq.width,
                             seq.height, self.radius, cfg, self.query.name, lambda n: seq[n].depth)
        crops, T_rv, used = [crop], [np.eye(4)], [self.ref.name]
        T_ref_world = invert_pose(self.T_world_ref)
        for n in names:
            f = seq[n]
            T_vw = invert_pose(np.asarray(f.T_world_cam, np.float64))
            c_v = T_vw[:3, :3] @ c_w + T_vw[:3, 3]
            cam = PinholeCamera.from_K(f.K, f.width, f.height)
            xy = np.array([cam.fx * c_v[0] / c_v[2] + cam.cx, cam.fy * c_v[1] / c_v[2] + cam.cy])
            try:
                crops.append(reference_crop(f.rgb, f.depth, cam, xy, float(c_v[2]), self.radius, self.crop_size,
                                            antialias=self.antialias))
            except ValueError:  # the sphere not entirely in front of that camera: no crop
                continue
            T_rv.append(T_ref_world @ np.asarray(f.T_world_cam, np.float64))
            used.append(n)
        self.used[i] = used
        return crop if len(crops) == 1 else stack_views(crops, T_rv, used)


__all__ = ["ViewConfig", "ViewSource", "BoundViews", "candidate_frames", "choose_views"]
