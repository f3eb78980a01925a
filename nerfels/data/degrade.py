"""Degraded copies of a synthetic sequence: real-data causes planted into exact data.

A synthetic room (``nerfels.data.synth``) has exact colour, depth and poses.  Real
sequences differ from it in ways that may bias a photometric term (docs/results.md
§3.18, §3.23, §3.30, §3.37, §3.41).  :func:`write_degraded_sequence` writes a copy of a
synth sequence with any of them planted, one at a time or together, while the pose files
(the truth) are copied byte for byte, so every drift is measured against the exact truth.

Causes (all off in the default :class:`DegradeConfig`; each frame's random draws come
from ``numpy.random.default_rng([seed, cause, frame])``, so switching one cause on or
off never changes another's draws):

* **exposure and white balance** (colour): every frame's linear colour ``c`` becomes
  ``clip(g_f g_fc c + b_f, 0, 1)`` with ``log g_f ~ N(0, gain_sigma^2)``, ``log g_fc ~
  N(0, wb_sigma^2)`` per channel and ``b_f ~ N(0, bias_sigma^2)``, rounded to uint8;
* **depth noise** (depth): ``z + N(0, (depth_noise_a + depth_noise_b z^2)^2)``, then
  quantised to steps of ``depth_quant_m`` (0: the files' own millimetres);
* **depth-edge artefacts** (depth): a pixel within ``edge_px`` pixels of a depth step
  (4-neighbours whose depths differ by more than ``edge_step_rel`` of the nearer) becomes
  a hole (0) with probability ``edge_hole_prob`` or, with probability
  ``edge_flying_prob``, a flying pixel: a uniform mix of the nearest and farthest valid
  depth within ``edge_px + 1`` pixels (so both sides of the step);
* **depth-to-colour registration** (depth): the depth map moved by ``(dx, dy)`` colour
  pixels, ``depth'(u, v) = depth(u - dx, v - dy)``: the integer part exactly, a
  fractional part bilinearly where the four samples are valid and within
  ``edge_step_rel`` of each other, else from the nearest sample (halves rounded up); 0 where it falls off
  the image;
* **motion blur** (colour, rendered): the mean of ``blur_samples`` renders at times
  ``s`` spread evenly over ``[-exposure / 2, exposure / 2]`` frames about the frame,
  each at the pose SE(3)-interpolated between the neighbouring trajectory frames
  (geodesic: ``T_i exp(a log(T_i^-1 T_{i+1}))``; the trajectory is closed, so frame
  ``N`` is frame 0);
* **rolling shutter** (colour, rendered): row ``v`` is exposed at ``tau (v - v0) / H``
  frames (``v0 = H / 2``, the centre row keeps the frame's pose; the convention of
  ``nerfels.eval.rolling_shutter``, ``tau > 0``: top row first), each row rendered at
  its own interpolated pose.  With blur too, each row's exposure window is centred on
  its row time.

The render-time causes rebuild the room from ``scene.json`` (``build_room`` of its
config; its trajectory is checked against the pose files).  The depth map is the
sharp, global-shutter one (a separate sensor).  Colour causes are applied before the
depth ones, in the order listed.  Written beside ``scene.json``: ``degrade.json``
(the config, the source, each frame's drawn gain / white balance / bias).
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from nerfels._config import check_fields
from nerfels.errors import ConfigError, DatasetError, did_you_mean
from nerfels.geometry.numpy_ops import se3_exp_np, se3_log_np

DEGRADE_FILE = "degrade.json"
_CAUSE_SEEDS = {"exposure": 1, "depth_noise": 2, "edges": 3}


@dataclass(frozen=True)
class DegradeConfig:
    """What to plant (every cause off by default; see the module docstring).

    Attributes:
        seed: seeds every random draw.
        gain_sigma, wb_sigma, bias_sigma: per-frame log-gain, per-channel log-gain and
            bias standard deviations (colour in [0, 1]).
        depth_noise_a, depth_noise_b: depth noise sigma = a + b z^2 (metres, z in metres).
        depth_quant_m: depth quantisation step in metres (0: off).
        edge_px, edge_step_rel, edge_hole_prob, edge_flying_prob: depth-edge artefacts.
        depth_shift_px: depth-to-colour registration shift (dx, dy) in pixels.
        blur_exposure: exposure time in frames (0: no blur); blur_samples renders per frame.
        rs_tau: rolling-shutter readout in frames (0: global shutter).
    """

    seed: int = 0
    gain_sigma: float = 0.0
    wb_sigma: float = 0.0
    bias_sigma: float = 0.0
    depth_noise_a: float = 0.0
    depth_noise_b: float = 0.0
    depth_quant_m: float = 0.0
    edge_px: int = 0
    edge_step_rel: float = 0.05
    edge_hole_prob: float = 0.0
    edge_flying_prob: float = 0.0
    depth_shift_px: tuple[float, float] = (0.0, 0.0)
    blur_exposure: float = 0.0
    blur_samples: int = 8
    rs_tau: float = 0.0

    def __post_init__(self) -> None:
        shift = tuple(float(x) for x in self.depth_shift_px) if np.ndim(self.depth_shift_px) == 1 else ()
        object.__setattr__(self, "depth_shift_px", shift)
        finite = all(math.isfinite(float(getattr(self, f.name))) for f in fields(self)
                     if f.name not in ("depth_shift_px",))
        check_fields(self, [
            ("seed", isinstance(self.seed, int) and 0 <= self.seed < 2**63, "an integer in [0, 2^63)"),
            ("gain_sigma", finite and self.gain_sigma >= 0, "a finite number >= 0"),
            ("wb_sigma", finite and self.wb_sigma >= 0, "a finite number >= 0"),
            ("bias_sigma", finite and self.bias_sigma >= 0, "a finite number >= 0"),
            ("depth_noise_a", finite and self.depth_noise_a >= 0, "a finite number >= 0"),
            ("depth_noise_b", finite and self.depth_noise_b >= 0, "a finite number >= 0"),
            ("depth_quant_m", finite and self.depth_quant_m >= 0, "a finite number >= 0"),
            ("edge_px", isinstance(self.edge_px, int) and 0 <= self.edge_px <= 50, "an integer in [0, 50]"),
            ("edge_step_rel", finite and 0 < self.edge_step_rel < 1, "in (0, 1)"),
            ("edge_hole_prob", finite and 0 <= self.edge_hole_prob <= 1, "in [0, 1]"),
            ("edge_flying_prob", finite and 0 <= self.edge_flying_prob <= 1 - self.edge_hole_prob,
             "in [0, 1 - edge_hole_prob]"),
            ("depth_shift_px", len(shift) == 2 and all(math.isfinite(x) and abs(x) <= 100 for x in shift),
             "two finite numbers dx,dy within +-100 px"),
            ("blur_exposure", finite and 0 <= self.blur_exposure <= 1, "in [0, 1] frames"),
            ("blur_samples", isinstance(self.blur_samples, int) and 1 <= self.blur_samples <= 256,
             "an integer in [1, 256]"),
            ("rs_tau", finite and abs(self.rs_tau) <= 1, "in [-1, 1] frames"),
        ])

    @property
    def renders(self) -> bool:
        """Whether the colour must be rendered again (blur or rolling shutter)."""
        return self.blur_exposure > 0 or self.rs_tau != 0


PRESETS: dict[str, dict] = {
    # docs/results.md §3.41: the magnitudes measured on the real sequences, scaled to the
    # demo room (320 x 240, 2.84 deg and 5.3 cm a frame).
    # Exposure: HoloLens' frame-rgb fits (§3.30) spread 0.09-0.16 in log-gain between the two
    # frames of a pair (the clean room reads 0.08-0.14 itself) and 0.035-0.075 between channels.
    "exposure": {"gain_sigma": 0.07, "wb_sigma": 0.04, "bias_sigma": 0.03},
    # HoloLens depth: plane residuals in 5x5 windows, sd = 1.4 mm + 0.22 mm/m^2 z^2 (1 mm steps).
    "depth-noise": {"depth_noise_a": 0.0014, "depth_noise_b": 0.00022, "depth_quant_m": 0.001},
    # Depth edges: an assumption, not a measurement.  HoloLens' depth holes are no more frequent
    # within 2 px of a depth step (26% of pixels) than elsewhere (33%, its regular hole pattern;
    # docs/results.md §3.41), so these sizes (holes or mixed, flying depths within 1 px of a
    # step) stand for a sensor's edge artefacts in general, not HoloLens'.
    "depth-edges": {"edge_px": 1, "edge_hole_prob": 0.5, "edge_flying_prob": 0.3},
    # redkitchen's registration (§3.18: dx +1, dy +4.1 px at 640 px wide), at 320 px.
    "registration": {"depth_shift_px": (0.5, 2.0)},
    # Rolling shutter: HoloLens' tau = 0.078 frames at 3.7 deg a frame (§3.37) sweeps 0.29 deg,
    # which the room's 2.84 deg a frame sweeps in 0.10 frames (and 5 mm, as HoloLens' 5.5).
    "rolling-shutter": {"rs_tau": 0.10},
    # Motion blur: HoloLens' exposure time is not measured; 0.25 room frames sweep 0.7 deg (3 px).
    "blur": {"blur_exposure": 0.25},
}
PRESETS["all"] = {k: v for name in ("exposure", "depth-noise", "depth-edges", "registration",
                                    "rolling-shutter", "blur") for k, v in PRESETS[name].items()}


def parse_degrade_options(items: list[str] | tuple[str, ...], presets: list[str] | tuple[str, ...] = ()) -> DegradeConfig:
    """``presets`` (names of ``PRESETS``, merged in order) then ``items``
    (``["gain_sigma=0.07", "depth_shift_px=0.5,2"]``, each overriding) -> a
    ``DegradeConfig``; one-line ``ConfigError`` naming the key or value that is wrong."""
    names = {f.name: f for f in fields(DegradeConfig)}
    kwargs: dict = {}
    for name in presets:
        if name not in PRESETS:
            raise ConfigError(f"degrade: unknown preset {name!r}{did_you_mean(name, PRESETS)} "
                              f"(known: {', '.join(PRESETS)})")
        kwargs.update(PRESETS[name])
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError(f"degrade: expected KEY=VALUE, got {item!r}")
        if key not in names:
            raise ConfigError(f"degrade: unknown key {key!r}{did_you_mean(key, names)} (known: {', '.join(names)})")
        try:
            if key == "depth_shift_px":
                parts = value.split(",")
                if len(parts) != 2:
                    raise ValueError
                kwargs[key] = (float(parts[0]), float(parts[1]))
            elif key in ("seed", "edge_px", "blur_samples"):
                kwargs[key] = int(value)
            else:
                kwargs[key] = float(value)
        except ValueError:
            want = "two numbers dx,dy" if key == "depth_shift_px" else (
                "an integer" if key in ("seed", "edge_px", "blur_samples") else "a number")
            raise ConfigError(f"degrade: {key}={value!r} is not {want}") from None
    return DegradeConfig(**kwargs)


# ---------------------------------------------------------------- SE(3) interpolation
def pose_at(poses: np.ndarray, t: float) -> np.ndarray:
    """The pose at time ``t`` (frames) of a closed trajectory ``poses [N, 4, 4]``: the SE(3)
    geodesic between frames ``floor(t)`` and ``floor(t) + 1`` (indices mod N).  At an
    integer ``t`` it is that frame's pose exactly."""
    N = len(poses)
    i = math.floor(t)
    a = t - i
    T0 = poses[i % N]
    if a == 0.0:
        return T0.copy()
    T1 = poses[(i + 1) % N]
    rel = np.linalg.solve(T0, T1)
    return T0 @ se3_exp_np(a * se3_log_np(rel))


# ---------------------------------------------------------------- colour
def render_colour(scene, K: np.ndarray, poses: np.ndarray, index: int, width: int, height: int,
                  blur_exposure: float = 0.0, blur_samples: int = 8, rs_tau: float = 0.0,
                  supersample: int = 1) -> np.ndarray:
    """Frame ``index``'s colour, float ``[H, W, 3]`` in [0, 1], with motion blur and / or a
    rolling shutter (see the module docstring), each pixel the mean over its ``supersample^2``
    sub-pixel rays (the sequence's own filter, ``SynthConfig.supersample``).  With blur and
    rolling shutter off it is ``render_frame``'s colour before rounding (``round(255 c)`` is its
    uint8 image exactly)."""
    from nerfels.data.synth import _cast_from_point, subpixel_directions

    sub = subpixel_directions(K, width, height, supersample)  # each [3, H W], camera frame
    offsets = [0.0] if blur_exposure <= 0 else list(
        (np.arange(blur_samples) + 0.5) / blur_samples * blur_exposure - blur_exposure / 2)
    out = np.zeros((3, height * width))
    if rs_tau == 0:
        for s in offsets:
            T = pose_at(poses, index + s)
            for dirs_cam in sub:
                out += _cast_from_point(scene, T[:3, 3].copy(), T[:3, :3] @ dirs_cam)[3]
    else:
        v0 = height / 2
        for v in range(height):
            cols = slice(v * width, (v + 1) * width)
            row_t = index + rs_tau * (v - v0) / height
            for s in offsets:
                T = pose_at(poses, row_t + s)
                for dirs_cam in sub:
                    out[:, cols] += _cast_from_point(scene, T[:3, 3].copy(), T[:3, :3] @ dirs_cam[:, cols])[3]
    if len(sub) > 1:  # the same order of operations as render_frame's: the sub-pixel mean first
        out /= len(sub)
    return (out / len(offsets)).T.reshape(height, width, 3)


def exposure_draws(config: DegradeConfig, index: int) -> tuple[np.ndarray, float]:
    """Frame ``index``'s per-channel gains ``[3]`` (``g_f g_fc``) and bias."""
    rng = np.random.default_rng([config.seed, _CAUSE_SEEDS["exposure"], index])
    g = math.exp(config.gain_sigma * rng.standard_normal())
    wb = np.exp(config.wb_sigma * rng.standard_normal(3))
    b = config.bias_sigma * rng.standard_normal()
    return g * wb, float(b)


def apply_exposure(rgb: np.ndarray, gains: np.ndarray, bias: float) -> np.ndarray:
    """``clip(gains * c + bias, 0, 1)`` of a colour image (uint8 or float in [0, 1]) as uint8."""
    c = rgb.astype(np.float64) / 255.0 if rgb.dtype == np.uint8 else np.asarray(rgb, np.float64)
    return np.round(np.clip(c * gains + bias, 0.0, 1.0) * 255.0).astype(np.uint8)


# ---------------------------------------------------------------- depth
def depth_steps(depth: np.ndarray, rel: float) -> np.ndarray:
    """Pixels ``[H, W]`` bool on either side of a depth step: 4-neighbours, both valid,
    whose depths differ by more than ``rel`` of the nearer."""
    step = np.zeros(depth.shape, bool)
    for axis in (0, 1):
        a = depth[1:] if axis == 0 else depth[:, 1:]
        b = depth[:-1] if axis == 0 else depth[:, :-1]
        j = (a > 0) & (b > 0) & (np.abs(a - b) > rel * np.minimum(a, b))
        if axis == 0:
            step[1:] |= j
            step[:-1] |= j
        else:
            step[:, 1:] |= j
            step[:, :-1] |= j
    return step


def shift_depth(depth: np.ndarray, dx: float, dy: float, rel: float = 0.05) -> np.ndarray:
    """``depth'(u, v) = depth(u - dx, v - dy)`` (see the module docstring)."""
    H, W = depth.shape
    if dx == 0 and dy == 0:
        return depth.copy()
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    su, sv = u - dx, v - dy
    u0, v0 = np.floor(su).astype(np.int64), np.floor(sv).astype(np.int64)
    fu, fv = su - u0, sv - v0
    out = np.zeros_like(depth)

    def get(uu, vv):
        ok = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        val = np.zeros(depth.shape, depth.dtype)
        val[ok] = depth[vv[ok], uu[ok]]
        return val

    if np.all(fu == 0) and np.all(fv == 0):
        return get(u0, v0)
    d00, d10, d01, d11 = get(u0, v0), get(u0 + 1, v0), get(u0, v0 + 1), get(u0 + 1, v0 + 1)
    stack = np.stack([d00, d10, d01, d11])
    lo, hi = stack.min(0), stack.max(0)
    smooth = (lo > 0) & (hi - lo <= rel * lo)
    bil = (d00 * (1 - fu) * (1 - fv) + d10 * fu * (1 - fv) + d01 * (1 - fu) * fv + d11 * fu * fv)
    # the nearest sample, halves rounded up (np.rint's halves-to-even would move a step at an exact
    # half-pixel shift on every other column only)
    nearest = get(np.floor(su + 0.5).astype(np.int64), np.floor(sv + 0.5).astype(np.int64))
    out[:] = np.where(smooth, bil, nearest)
    return out


def degrade_depth(depth: np.ndarray, config: DegradeConfig, index: int) -> np.ndarray:
    """Frame ``index``'s depth (metres, 0 = none) with the depth causes of ``config``:
    registration shift, edge artefacts, noise, quantisation (in that order)."""
    d = np.asarray(depth, np.float64)
    if config.depth_shift_px != (0.0, 0.0):
        d = shift_depth(d, *config.depth_shift_px, rel=config.edge_step_rel)
    if config.edge_px > 0 and (config.edge_hole_prob > 0 or config.edge_flying_prob > 0):
        import cv2

        rng = np.random.default_rng([config.seed, _CAUSE_SEEDS["edges"], index])
        k = 2 * config.edge_px + 1
        near = cv2.dilate(depth_steps(d, config.edge_step_rel).astype(np.uint8), np.ones((k, k), np.uint8)) > 0
        near &= d > 0
        x = rng.random(d.shape)
        hole = near & (x < config.edge_hole_prob)
        fly = near & ~hole & (x < config.edge_hole_prob + config.edge_flying_prob)
        big = np.where(d > 0, d, 0.0)
        small = np.where(d > 0, d, np.inf)
        box = np.ones((k + 2, k + 2), np.uint8)  # radius edge_px + 1: always spans the step
        hi = cv2.dilate(big, box)
        lo = cv2.erode(small, box)
        mix = rng.random(d.shape)
        d = d.copy()
        d[fly] = lo[fly] + mix[fly] * (hi[fly] - lo[fly])
        d[hole] = 0.0
    valid = d > 0
    if config.depth_noise_a > 0 or config.depth_noise_b > 0:
        rng = np.random.default_rng([config.seed, _CAUSE_SEEDS["depth_noise"], index])
        sigma = config.depth_noise_a + config.depth_noise_b * d**2
        d = np.where(valid, d + sigma * rng.standard_normal(d.shape), 0.0)
        d[d <= 0] = 0.0
        valid = d > 0
    if config.depth_quant_m > 0:
        d = np.where(valid, np.round(d / config.depth_quant_m) * config.depth_quant_m, 0.0)
    return d


# ---------------------------------------------------------------- the sequence
def _read_scene_info(src: Path) -> dict:
    from nerfels.data.synth import GENERATOR, SCENE_FILE

    try:
        info = json.loads((src / SCENE_FILE).read_text())
    except OSError:
        raise DatasetError(src / SCENE_FILE, "is missing: SRC must be a `nerfels synth` output") from None
    except ValueError as exc:
        raise DatasetError(src / SCENE_FILE, f"is not JSON ({exc})") from None
    if not isinstance(info, dict) or info.get("generator") != GENERATOR:
        raise DatasetError(src / SCENE_FILE, f"was not written by {GENERATOR}")
    if (src / DEGRADE_FILE).exists():
        raise DatasetError(src / DEGRADE_FILE, "SRC is itself a degraded copy: degrade the clean sequence")
    return info


def _room(info: dict, src: Path):
    """The scene and trajectory of ``scene.json``, rebuilt, checked against the pose files."""
    from nerfels.data.synth import SynthConfig, build_room, room_trajectory

    if info.get("scene", {}).get("kind") != "room":
        raise DatasetError(src / "scene.json", "blur and rolling shutter need a procedural room (scene.kind 'room')")
    try:
        config = SynthConfig(**info["config"])
    except (KeyError, TypeError) as exc:
        raise DatasetError(src / "scene.json", f"its config cannot be read ({exc})") from None
    scene = build_room(config)
    poses, _ = room_trajectory(scene, config)
    for i in range(config.frames):
        on_file = np.loadtxt(src / f"frame-{i:06d}.pose.txt")
        if np.abs(on_file - poses[i]).max() > 2e-9:
            raise DatasetError(src / f"frame-{i:06d}.pose.txt", "differs from the room rebuilt from scene.json")
    return scene, config, poses


def degrade_frame(src: Path, info: dict, config: DegradeConfig, index: int, room=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Frame ``index`` of ``src`` degraded: (rgb uint8 ``[H, W, 3]``, depth metres, record)."""
    import cv2

    stem = src / f"frame-{index:06d}"
    depth_mm = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED)
    if depth_mm is None:
        raise DatasetError(f"{stem}.depth.png", "cannot be read")
    record: dict = {}
    if config.renders:
        scene, sc, poses = room
        colour = render_colour(scene, sc.K, poses, index, sc.width, sc.height,
                               config.blur_exposure, config.blur_samples, config.rs_tau, sc.supersample)
    else:
        bgr = cv2.imread(f"{stem}.color.png", cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"{stem}.color.png", "cannot be read")
        colour = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float64) / 255.0
    gains, bias = exposure_draws(config, index)
    if config.gain_sigma > 0 or config.wb_sigma > 0 or config.bias_sigma > 0:
        record = {"gains": gains.tolist(), "bias": bias}
    rgb = apply_exposure(colour, gains, bias)
    depth = degrade_depth(depth_mm.astype(np.float64) / 1000.0, config, index)
    return rgb, depth, record


def write_degraded_sequence(src: str | Path, out: str | Path, config: DegradeConfig, *, overwrite: bool = False,
                            progress: bool = True) -> Path:
    """Write ``src`` (a ``nerfels synth`` output) degraded by ``config`` into ``out``.

    Pose files, intrinsics, normals and ``scene.json`` are copied unchanged (the exact
    truth); colour and depth are written degraded; ``degrade.json`` records ``config``,
    the source and each frame's exposure draws.  Written into a temporary sibling folder
    that replaces ``out`` only when complete.  ``out`` may be missing or empty; a non-empty
    folder, an earlier degraded copy too, is kept (``nerfels.errors.OutputExistsError``, one
    line naming it, before anything is read) unless ``overwrite`` (``nerfels degrade
    --overwrite``; before session 20 an earlier degraded copy was replaced silently).
    """
    from nerfels.data.synth import SCENE_FILE, write_frame
    from nerfels.jsonio import dumps
    from nerfels.progress import progress as progress_bar

    src, out = Path(src), Path(out)
    info = _read_scene_info(src)
    if out.resolve() == src.resolve():
        raise DatasetError(out, "OUT must differ from SRC")
    if out.exists() and not out.is_dir():
        raise DatasetError(out, "exists and is not a folder")
    from nerfels.errors import keep_existing

    keep_existing("out", out, overwrite=overwrite, how="pass overwrite=True (the CLI's --overwrite) to replace it")
    n = int(info["frames"])
    room = _room(info, src) if config.renders else None
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    tmp.chmod(0o755)
    try:
        frames = {}
        bar = progress_bar(total=n, desc=f"degrade {out.name}", unit="frame", disable=not progress)
        for i in range(n):
            rgb, depth, rec = degrade_frame(src, info, config, i, room)
            normals = np.load(src / f"frame-{i:06d}.normal.npy", allow_pickle=False)
            write_frame(tmp, i, rgb, depth, normals, np.eye(4))
            shutil.copyfile(src / f"frame-{i:06d}.pose.txt", tmp / f"frame-{i:06d}.pose.txt")
            if rec:
                frames[f"frame-{i:06d}"] = rec
            bar.update()
        bar.close()
        for name in ("camera-intrinsics.txt", SCENE_FILE):
            shutil.copyfile(src / name, tmp / name)
        record = {"source": str(src.resolve()), "config": {**asdict(config), "depth_shift_px": list(config.depth_shift_px)},
                  "causes": describe(config), "frames": frames,
                  "notes": "poses, intrinsics, normals and scene.json copied unchanged (the exact truth)"}
        (tmp / DEGRADE_FILE).write_text(dumps(record, indent=2, sort_keys=True) + "\n")
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            out.replace(old)
            tmp.replace(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.replace(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def describe(config: DegradeConfig) -> list[str]:
    """The causes ``config`` switches on, in words."""
    c = config
    out = []
    if c.gain_sigma or c.wb_sigma or c.bias_sigma:
        out.append(f"exposure: log-gain sd {c.gain_sigma}, white-balance log-gain sd {c.wb_sigma}, bias sd {c.bias_sigma}")
    if c.depth_noise_a or c.depth_noise_b:
        out.append(f"depth noise sd {c.depth_noise_a} + {c.depth_noise_b} z^2 m")
    if c.depth_quant_m:
        out.append(f"depth quantised to {c.depth_quant_m} m")
    if c.edge_px and (c.edge_hole_prob or c.edge_flying_prob):
        out.append(f"depth edges: within {c.edge_px} px, holes p={c.edge_hole_prob}, flying p={c.edge_flying_prob}")
    if c.depth_shift_px != (0.0, 0.0):
        out.append(f"depth shifted by {c.depth_shift_px} px")
    if c.blur_exposure:
        out.append(f"motion blur over {c.blur_exposure} frames ({c.blur_samples} renders)")
    if c.rs_tau:
        out.append(f"rolling shutter tau {c.rs_tau} frames")
    return out
