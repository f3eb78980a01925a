"""Procedural indoor rooms for ``nerfels.data.synth``: textured primitives and their placement.

A room is built from a handful of primitives (the room's own floor, ceiling and walls,
boxes, tables, chairs, shelves with books, cylinders and framed photographs on the walls).
Every primitive is a set of triangles that carries, per corner, its texture coordinates
(in texels of one texture of the bundled library), so the albedo of a surface point is a
fixed function of its position: the same in every view.

World frame of a room: metres, ``+z`` up, the floor is ``z = 0``, and the room spans
``[0, length] x [0, depth] x [0, height]``.

Textures are images that ship inside scikit-image (``skimage.data``); none needs a
download. Grey images are tinted so that the room is not grey.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

TEXTURE_SIZE = 512  # every texture is resampled to a square of this many texels

# name -> (skimage.data function, RGB tint, metres per texel when tiled)
# The tint multiplies the image (grey images become coloured, photos keep theirs).
TEXTURE_LIBRARY: dict[str, tuple[str, tuple[float, float, float], float]] = {
    "brick": ("brick", (0.95, 0.62, 0.48), 2.2 / TEXTURE_SIZE),
    "grass": ("grass", (0.55, 0.78, 0.42), 1.6 / TEXTURE_SIZE),
    "gravel": ("gravel", (0.82, 0.76, 0.66), 1.4 / TEXTURE_SIZE),
    "moon": ("moon", (0.92, 0.92, 1.0), 2.5 / TEXTURE_SIZE),
    "cell": ("cell", (0.95, 0.9, 0.8), 2.0 / TEXTURE_SIZE),
    "page": ("page", (1.0, 0.97, 0.9), 1.2 / TEXTURE_SIZE),
    "text": ("text", (0.9, 0.95, 1.0), 1.2 / TEXTURE_SIZE),
    "coins": ("coins", (0.85, 0.7, 0.45), 0.9 / TEXTURE_SIZE),
    "clock": ("clock", (0.8, 0.86, 0.95), 0.9 / TEXTURE_SIZE),
    "camera": ("camera", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "astronaut": ("astronaut", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "chelsea": ("chelsea", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "coffee": ("coffee", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "rocket": ("rocket", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "hubble_deep_field": ("hubble_deep_field", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "immunohistochemistry": ("immunohistochemistry", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "colorwheel": ("colorwheel", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "cat": ("cat", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "retina": ("retina", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
    "motorcycle": ("stereo_motorcycle", (1.0, 1.0, 1.0), 1.0 / TEXTURE_SIZE),
}

WALL_TEXTURES = ("brick", "moon", "cell", "page", "text", "gravel")
FLOOR_TEXTURES = ("gravel", "grass", "coins")
CEILING_TEXTURES = ("moon", "cell", "page")
FURNITURE_TEXTURES = ("gravel", "coins", "clock", "grass", "brick", "cell")
BOOK_TEXTURES = ("text", "page", "coins", "clock")
PHOTO_TEXTURES = (
    "astronaut", "chelsea", "coffee", "rocket", "hubble_deep_field", "immunohistochemistry",
    "colorwheel", "cat", "retina", "motorcycle", "camera",
)


@functools.lru_cache(maxsize=None)
def load_texture(name: str) -> tuple[np.ndarray, float]:
    """Load one library texture: (float32 RGB ``[S, S, 3]`` in ``[0, 1]``, width / height of the original).

    Cached per process (read-only arrays): decoding the photographs dominates building a room.

    The image is resampled to ``TEXTURE_SIZE`` squared with area averaging and
    multiplied by its tint; the original aspect ratio is returned so that photographs
    can be hung without distortion.
    """
    import cv2
    import skimage.data

    func, tint, _ = TEXTURE_LIBRARY[name]
    img = getattr(skimage.data, func)()
    if isinstance(img, tuple):  # stereo_motorcycle returns (left, right, disparity)
        img = img[0]
    img = np.asarray(img)
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3].astype(np.float32) / 255.0
    aspect = img.shape[1] / img.shape[0]
    img = cv2.resize(img, (TEXTURE_SIZE, TEXTURE_SIZE), interpolation=cv2.INTER_AREA)
    img = np.clip(img * np.asarray(tint, np.float32), 0.0, 1.0)
    img.setflags(write=False)  # cached and shared between scenes
    return img, float(aspect)


@dataclass
class MeshBuilder:
    """Accumulates textured triangles: positions, per-corner texel coordinates, texture and tint per face."""

    texture_names: list[str] = field(default_factory=list)
    vertices: list[np.ndarray] = field(default_factory=list)  # each [3k, 3], three corners per face
    uv: list[np.ndarray] = field(default_factory=list)  # each [k, 3, 2]
    texture: list[np.ndarray] = field(default_factory=list)  # each [k]
    tint: list[np.ndarray] = field(default_factory=list)  # each [k, 3]

    def texture_id(self, name: str) -> int:
        if name not in self.texture_names:
            self.texture_names.append(name)
        return self.texture_names.index(name)

    def add_triangles(self, corners: np.ndarray, uv: np.ndarray, texture: str, tint=(1.0, 1.0, 1.0)) -> None:
        """Add faces ``corners [k, 3, 3]`` with texel coordinates ``uv [k, 3, 2]``."""
        k = len(corners)
        self.vertices.append(np.asarray(corners, np.float64).reshape(-1, 3))
        self.uv.append(np.asarray(uv, np.float64).reshape(k, 3, 2))
        self.texture.append(np.full(k, self.texture_id(texture), np.int32))
        self.tint.append(np.tile(np.asarray(tint, np.float32), (k, 1)))

    def add_quad(self, quad: np.ndarray, texture: str, tint=(1.0, 1.0, 1.0), uv_offset=(0.0, 0.0), fit: bool = False) -> None:
        """Add a planar quad ``[4, 3]`` (corners c0 c1 c2 c3 in order around it).

        Texture axes: ``u`` along ``c1 - c0``, ``v`` along ``c3 - c0`` (for walls c0 is the
        top-left corner seen from the front, so images are upright). Tiled (``fit=False``):
        one texel per ``metres_per_texel`` of the library, shifted by ``uv_offset`` texels.
        Fitted (``fit=True``): the whole image spans the quad, texel centres 0 and S-1 on
        its edges.
        """
        quad = np.asarray(quad, np.float64)
        eu, ev = quad[1] - quad[0], quad[3] - quad[0]
        lu, lv = np.linalg.norm(eu), np.linalg.norm(ev)
        rel = quad - quad[0]
        if fit:
            s = TEXTURE_SIZE - 1
            uv = np.stack([rel @ eu / lu**2 * s, rel @ ev / lv**2 * s], axis=1)
        else:
            mpt = TEXTURE_LIBRARY[texture][2]
            uv = np.stack([rel @ (eu / lu), rel @ (ev / lv)], axis=1) / mpt + np.asarray(uv_offset)
        tris = np.array([[0, 1, 2], [0, 2, 3]])
        self.add_triangles(quad[tris], uv[tris], texture, tint)

    def add_box(self, lo, hi, yaw: float, origin, texture: str, rng: np.random.Generator, tint=(1.0, 1.0, 1.0)) -> None:
        """Add a box ``[lo, hi]`` (object coordinates) rotated by ``yaw`` about z and moved to ``origin``."""
        for quad in _box_quads(np.asarray(lo, float), np.asarray(hi, float)):
            offset = rng.uniform(0, TEXTURE_SIZE, 2)  # so that neighbouring boxes do not repeat
            self.add_quad(_place(quad, yaw, origin), texture, tint, uv_offset=offset)

    def add_cylinder(self, radius: float, height: float, origin, texture: str, tint=(1.0, 1.0, 1.0), sections: int = 32) -> None:
        """Add a closed vertical cylinder standing on ``origin`` (its bottom centre)."""
        import trimesh

        cyl = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
        tri = cyl.vertices[cyl.faces] + np.array([0.0, 0.0, height / 2])  # [k, 3, 3], bottom at z=0
        mpt = TEXTURE_LIBRARY[texture][2]
        side = np.abs(cyl.face_normals[:, 2]) < 0.5
        # Side faces: cylindrical mapping, unwrapped per face so no face straddles the seam.
        theta = np.arctan2(tri[..., 1], tri[..., 0])  # [k, 3]
        theta = theta[:, :1] + np.angle(np.exp(1j * (theta - theta[:, :1])))
        uv_side = np.stack([theta * radius, height - tri[..., 2]], axis=-1) / mpt
        uv_cap = tri[..., :2] / mpt
        uv = np.where(side[:, None, None], uv_side, uv_cap)
        self.add_triangles(tri + np.asarray(origin, float), uv, texture, tint)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(corners ``[F, 3, 3]``, texel uv ``[F, 3, 2]``, texture id ``[F]``, tint ``[F, 3]``)."""
        return (
            np.concatenate(self.vertices).reshape(-1, 3, 3),
            np.concatenate(self.uv),
            np.concatenate(self.texture),
            np.concatenate(self.tint),
        )


def _box_quads(lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """The six faces of an axis-aligned box, each ``[4, 3]``, vertical ones top-left first seen from outside."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    return [
        np.array([[x0, y0, z1], [x1, y0, z1], [x1, y0, z0], [x0, y0, z0]]),  # -y face
        np.array([[x1, y0, z1], [x1, y1, z1], [x1, y1, z0], [x1, y0, z0]]),  # +x face
        np.array([[x1, y1, z1], [x0, y1, z1], [x0, y1, z0], [x1, y1, z0]]),  # +y face
        np.array([[x0, y1, z1], [x0, y0, z1], [x0, y0, z0], [x0, y1, z0]]),  # -x face
        np.array([[x0, y0, z1], [x0, y1, z1], [x1, y1, z1], [x1, y0, z1]]),  # top
        np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0]]),  # bottom
    ]


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _place(points: np.ndarray, yaw: float, origin) -> np.ndarray:
    """Rotate object-frame ``points [..., 3]`` by ``yaw`` about z and translate them to ``origin``."""
    return points @ _rot_z(yaw).T + np.asarray(origin, float)


# --------------------------------------------------------------------------- furniture
# Each builder takes object-frame sizes; the object's frame has its origin at the centre
# of its footprint on the floor and its front facing -y (towards the room when its back
# is against a wall).


def _add_table(b: MeshBuilder, size, yaw, origin, texture, rng) -> None:
    w, d, h = size
    top, leg = 0.04, 0.05
    b.add_box([-w / 2, -d / 2, h - top], [w / 2, d / 2, h], yaw, origin, texture, rng)
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (w / 2 - leg), sy * (d / 2 - leg)
            b.add_box([cx - leg / 2, cy - leg / 2, 0], [cx + leg / 2, cy + leg / 2, h - top], yaw, origin, texture, rng)


def _add_chair(b: MeshBuilder, size, yaw, origin, texture, rng) -> None:
    w, d, h = size
    seat_h, back_t = 0.45, 0.04
    _add_table(b, (w, d, seat_h), yaw, origin, texture, rng)
    # Back rest along the +y edge (the chair faces -y, like every object's front).
    b.add_box([-w / 2, d / 2 - back_t, seat_h], [w / 2, d / 2, h], yaw, origin, texture, rng)


def _add_shelf(b: MeshBuilder, size, yaw, origin, texture, rng) -> list[str]:
    w, d, h = size
    t = 0.03
    b.add_box([-w / 2, -d / 2, 0], [-w / 2 + t, d / 2, h], yaw, origin, texture, rng)
    b.add_box([w / 2 - t, -d / 2, 0], [w / 2, d / 2, h], yaw, origin, texture, rng)
    # Back panel and boards fit between the sides: parts may touch but never share a
    # visible plane, which would make the nearer surface ambiguous (z-fighting).
    b.add_box([-w / 2 + t, d / 2 - t, 0], [w / 2 - t, d / 2, h], yaw, origin, texture, rng)
    n_boards = max(2, int(h / 0.4))
    levels = np.linspace(0, h - t, n_boards + 1)
    books_used: list[str] = []
    for k, z in enumerate(levels):
        b.add_box([-w / 2 + t, -d / 2, z], [w / 2 - t, d / 2 - t, z + t], yaw, origin, texture, rng)
        if k == len(levels) - 1:
            break
        # A row of books on this board, leaving gaps so the back panel shows.
        x = -w / 2 + t + rng.uniform(0.0, 0.1)
        gap = levels[k + 1] - z - t
        while True:
            bw = rng.uniform(0.03, 0.09)
            if x + bw > w / 2 - t - 0.01:
                break
            bh = rng.uniform(0.5, 0.9) * gap
            bd = rng.uniform(0.6, 0.95) * (d - t)
            name = BOOK_TEXTURES[rng.integers(len(BOOK_TEXTURES))]
            tint = tuple(rng.uniform(0.35, 1.0, 3))
            b.add_box([x, d / 2 - t - bd, z + t], [x + bw, d / 2 - t, z + t + bh], yaw, origin, name, rng, tint=tint)
            books_used.append(name)
            x += bw + (rng.uniform(0.05, 0.2) if rng.random() < 0.15 else 0.002)
    return sorted(set(books_used))


def _add_cabinet(b: MeshBuilder, size, yaw, origin, texture, rng) -> None:
    w, d, h = size
    b.add_box([-w / 2, -d / 2, 0], [w / 2, d / 2, h], yaw, origin, texture, rng)


FURNITURE = {
    # type -> (size ranges (w, d, h) in metres, builder)
    "table": (((0.8, 1.6), (0.6, 0.9), (0.7, 0.78)), _add_table),
    "chair": (((0.4, 0.5), (0.4, 0.5), (0.85, 1.0)), _add_chair),
    "shelf": (((0.7, 1.4), (0.3, 0.4), (1.2, 2.0)), _add_shelf),
    "cabinet": (((0.5, 1.2), (0.4, 0.6), (0.5, 1.3)), _add_cabinet),
    "cylinder": (((0.25, 0.5), (0.25, 0.5), (0.4, 1.1)), None),
}


@dataclass(frozen=True)
class RoomLayout:
    """What ``build_room_geometry`` made: sizes, light, the objects (as JSON-able dicts) and the free ellipse."""

    size: tuple[float, float, float]  # (length x, depth y, height z) in metres
    light_position: tuple[float, float, float]
    objects: tuple[dict, ...]
    view_axis: tuple[float, float]  # unit (x, y): the direction the cameras look on average
    camera_centre: tuple[float, float]  # centre (x, y) of the ellipse the camera centres follow
    camera_axes: tuple[tuple[float, float], tuple[float, float]]  # its two semi-axis vectors (forward, lateral)


def _footprint(size, yaw, origin) -> np.ndarray:
    """Corners ``[4, 2]`` of an object's footprint on the floor."""
    w, d = size[0], size[1]
    c = np.array([[-w / 2, -d / 2, 0], [w / 2, -d / 2, 0], [w / 2, d / 2, 0], [-w / 2, d / 2, 0]])
    return _place(c, yaw, origin)[:, :2]


def _polygons_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Separating-axis test for two convex quads ``[4, 2]``, each grown by ``margin``."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            pa, pb = a @ axis, b @ axis
            if pa.max() + margin < pb.min() or pb.max() + margin < pa.min():
                return False
    return True


def _distance_to_ellipse_curve(points: np.ndarray, centre, axis1, axis2) -> float:
    """Smallest distance between the edges of a closed polygon ``points [4, 2]`` and the ellipse
    ``centre + cos(t) axis1 + sin(t) axis2``."""
    t = np.linspace(0, 2 * np.pi, 256, endpoint=False)[:, None]
    curve = np.asarray(centre) + np.cos(t) * np.asarray(axis1) + np.sin(t) * np.asarray(axis2)  # [256, 2]
    best = np.inf
    for i in range(len(points)):
        p, q = points[i], points[(i + 1) % len(points)]
        seg = q - p
        s = np.clip(((curve - p) @ seg) / (seg @ seg), 0, 1)
        best = min(best, float(np.linalg.norm(curve - (p + s[:, None] * seg), axis=1).min()))
    return best


def build_room_geometry(rng: np.random.Generator, n_objects: int, n_photos: int) -> tuple[MeshBuilder, RoomLayout]:
    """Lay out a room from ``rng``: its shell, furniture against the walls and photos on them.

    The camera moves on an ellipse around the room's centre (see ``synth.room_trajectory``);
    objects are placed so that none comes within 0.45 m of that ellipse, which lies in the
    back half of the room as seen along ``view_axis``.
    """
    L, D, H = rng.uniform(5.0, 7.0), rng.uniform(4.0, 5.5), rng.uniform(2.6, 3.0)
    b = MeshBuilder()
    objects: list[dict] = []

    def pick(names):
        return names[rng.integers(len(names))]

    # Shell: quads seen from inside, walls top-left first so their images are upright.
    floor_tex, ceil_tex = pick(FLOOR_TEXTURES), pick(CEILING_TEXTURES)
    b.add_quad(np.array([[0, D, 0], [L, D, 0], [L, 0, 0], [0, 0, 0]], float), floor_tex)
    b.add_quad(np.array([[0, 0, H], [L, 0, H], [L, D, H], [0, D, H]], float), ceil_tex)
    walls = [  # (top-left, top-right) seen from inside, inward normal
        (np.array([0, 0, H]), np.array([L, 0, H]), np.array([0, 1, 0])),  # y = 0
        (np.array([L, 0, H]), np.array([L, D, H]), np.array([-1, 0, 0])),  # x = L
        (np.array([L, D, H]), np.array([0, D, H]), np.array([0, -1, 0])),  # y = D
        (np.array([0, D, H]), np.array([0, 0, H]), np.array([1, 0, 0])),  # x = 0
    ]
    wall_tex = []
    for tl, tr, _ in walls:
        name = pick(WALL_TEXTURES)
        wall_tex.append(name)
        down = np.array([0, 0, -H])
        b.add_quad(np.stack([tl, tr, tr + down, tl + down]).astype(float), name, uv_offset=rng.uniform(0, TEXTURE_SIZE, 2))
    objects.append({"type": "room", "size": [L, D, H], "floor": floor_tex, "ceiling": ceil_tex, "walls": wall_tex})

    # The cameras look along the room's long axis (either way) from an ellipse in the back
    # half, so that the far wall is 3-4 m away: frames 10 apart then keep 40-80% overlap.
    forward = np.array([1.0, 0.0]) * (1 if rng.random() < 0.5 else -1)
    lateral = np.array([-forward[1], forward[0]])
    centre = np.array([L / 2, D / 2]) - forward * 0.3 * L / 2
    axis_f, axis_l = forward * 0.4, lateral * max(0.3, 0.5 * (D / 2 - 1.0))
    footprints: list[np.ndarray] = []
    types = list(FURNITURE)
    tries = 0
    while len(footprints) < n_objects and tries < 400:
        tries += 1
        kind = types[rng.integers(len(types))]
        ranges, builder = FURNITURE[kind]
        size = [rng.uniform(lo, hi) for lo, hi in ranges]
        if kind == "cylinder":
            size[1] = size[0]
        wall = int(rng.integers(4))
        tl, tr, normal = walls[wall]
        along = tr - tl
        wall_len = np.linalg.norm(along)
        s = rng.uniform(size[0] / 2 + 0.05, wall_len - size[0] / 2 - 0.05)
        # Against the wall, front facing the room; a little yaw jitter off the wall.
        gap = rng.uniform(0.03, 0.15)
        pos = tl[:2] + along[:2] / wall_len * s + normal[:2] * (size[1] / 2 + gap)
        yaw = float(np.arctan2(normal[1], normal[0]) - np.pi / 2 + rng.uniform(-0.12, 0.12))
        if kind in ("table", "chair", "cylinder") and rng.random() < 0.5:
            # Some free-standing pieces further into the room.
            pos = pos + normal[:2] * rng.uniform(0.2, 0.6)
            yaw += rng.uniform(-0.6, 0.6)
        origin = np.array([pos[0], pos[1], 0.0])
        fp = _footprint(size, yaw, origin)
        if fp[:, 0].min() < 0.01 or fp[:, 1].min() < 0.01 or fp[:, 0].max() > L - 0.01 or fp[:, 1].max() > D - 0.01:
            continue
        if any(_polygons_overlap(fp, other, 0.05) for other in footprints):
            continue
        if _distance_to_ellipse_curve(fp, centre, axis_f, axis_l) < 0.45:
            continue
        texture = pick(FURNITURE_TEXTURES)
        tint = tuple(float(x) for x in rng.uniform(0.6, 1.0, 3))
        record = {"type": kind, "position": origin.tolist(), "size": [float(x) for x in size],
                  "yaw_deg": float(np.degrees(yaw)), "texture": texture}
        if kind == "cylinder":
            b.add_cylinder(size[0] / 2, size[2], origin, texture, tint)
        elif kind == "shelf":
            record["book_textures"] = _add_shelf(b, size, yaw, origin, texture, rng)
        else:
            builder(b, size, yaw, origin, texture, rng)
        objects.append(record)
        footprints.append(fp)

    # Photographs: thin boxes on the walls, front face showing the whole image.
    hung: dict[int, list[tuple[float, float]]] = {k: [] for k in range(4)}
    tries = 0
    n_hung = 0
    while n_hung < n_photos and tries < 200:
        tries += 1
        name = pick(PHOTO_TEXTURES)
        wall = int(rng.integers(4))
        tl, tr, normal = walls[wall]
        along = (tr - tl) / np.linalg.norm(tr - tl)
        wall_len = np.linalg.norm(tr - tl)
        aspect = PHOTO_ASPECT[name]
        ph = rng.uniform(0.5, 0.9)
        pw = ph * aspect
        if pw > wall_len - 0.4:
            continue
        s = rng.uniform(0.2 + pw / 2, wall_len - 0.2 - pw / 2)
        if any(abs(s - s2) < (pw + w2) / 2 + 0.1 for s2, w2 in hung[wall]):
            continue
        z_top = rng.uniform(1.4 + ph / 2, min(H - 0.15, 2.2 + ph / 2))
        hung[wall].append((s, pw))
        n_hung += 1
        depth = 0.02
        left = tl + along * (s - pw / 2) + normal * depth
        left[2] = z_top
        right = left + along * pw
        down = np.array([0.0, 0.0, -ph])
        front = np.stack([left, right, right + down, left + down])
        b.add_quad(front, name, fit=True)
        # The frame's four thin sides (its back touches the wall and is never seen).
        back = front - normal * depth
        for i in range(4):
            j = (i + 1) % 4
            b.add_quad(np.stack([back[i], back[j], front[j], front[i]]), "gravel", tint=(0.3, 0.25, 0.2))
        objects.append({"type": "photo", "position": ((left + right) / 2 + down / 2).tolist(),
                        "size": [float(pw), float(depth), float(ph)], "wall": wall, "texture": name})

    light = (float(rng.uniform(0.3, 0.7) * L), float(rng.uniform(0.3, 0.7) * D), float(H - 0.1))
    layout = RoomLayout(size=(float(L), float(D), float(H)), light_position=light, objects=tuple(objects),
                        view_axis=tuple(float(x) for x in forward), camera_centre=tuple(float(x) for x in centre),
                        camera_axes=(tuple(float(x) for x in axis_f), tuple(float(x) for x in axis_l)))
    return b, layout


# Aspect ratios (width / height) of the photographs, known without decoding them so that
# building a layout loads no image; the tests check them against the images.
PHOTO_ASPECT: dict[str, float] = {
    "astronaut": 1.0, "chelsea": 451 / 300, "coffee": 600 / 400, "rocket": 640 / 427,
    "hubble_deep_field": 1000 / 872, "immunohistochemistry": 1.0, "colorwheel": 371 / 370,
    "cat": 451 / 300, "retina": 1.0, "motorcycle": 741 / 500, "camera": 1.0,
}
