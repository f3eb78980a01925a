"""The sequence's trajectory in the viser scene: every camera a small frustum to click.

The first screen of ``nerfels view`` before a pair is chosen, and the context around
one after: ``Trajectory`` adds

- ``/trajectory``: a frame node whose pose is ``T_anchor_world``: the world seen from
  the shown pair's reference camera (the frame every other node of the app lives in,
  ``scene``), or from the first frame before a pair is shown;
- ``/trajectory/cam/<i>``: frame ``i``'s camera at its ``T_world_cam`` (grey, no image,
  one per frame); a click on one calls ``on_click(i)``;
- ``/trajectory/points``: the depth of ``POINT_FRAMES`` frames spread over the
  sequence, back-projected into the world and downsampled to at most ``MAX_POINTS``.

Frame poses come from ``Sequence.poses`` (known when the sequence is opened), so only
the few point-cloud frames are read from disk.

The first screen's camera frames the trajectory (``frame_view``): it looks at the
cameras' centre from above and behind the anchor camera, far enough that every camera
lies inside the part of the window the two panels leave visible (``VISIBLE_FRACTION``
of its width at 1400 x 900); a shown pair re-frames the view on the pair (``scene``).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from nerfels.data.frame import Sequence
from nerfels.geometry.numpy_ops import invert_pose
from nerfels_viz.rerun_sink import depth_points
from nerfels_viz.viser_app.scene import pose_to_viser

ROOT = "/trajectory"
POINT_FRAMES = 6  # frames whose depth makes the trajectory's point cloud
MAX_POINTS = 30000
COLOURS = {"camera": (150, 150, 150), "picked": (80, 160, 255)}
VISIBLE_FRACTION = 0.5  # of the window's width between the left dock (360 px) and the controls (~340 px) at 1400
VIEW_FOV_DEG = 75.0  # viser's initial vertical field of view
VIEW_ASPECT = 1400 / 900


def frame_view(points: np.ndarray,  # [N, 3] in the scene's frame (OpenCV axes: up is -y)
               fov_deg: float = VIEW_FOV_DEG, aspect: float = VIEW_ASPECT,
               visible: float = VISIBLE_FRACTION, margin: float = 1.15) -> tuple[np.ndarray, np.ndarray]:
    """(camera position ``[3]``, look-at ``[3]``) that shows every point of ``points``
    inside the central ``visible`` share of the view's width and inside its height: the
    look-at is the points' bounding-box centre, the camera above and behind it (along
    ``(0, -1, -1) / sqrt(2)``) at the distance where the sphere around the points fits the
    narrower of the two half angles, times ``margin``."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    P = P[np.isfinite(P).all(-1)]
    if len(P) == 0:
        return np.array([0.0, -1.0, -1.0]), np.zeros(3)
    centre = 0.5 * (P.min(0) + P.max(0))
    radius = max(float(np.linalg.norm(P - centre, axis=-1).max()), 1e-3)
    tan_v = np.tan(np.radians(fov_deg) / 2)
    half = min(np.arctan(tan_v), np.arctan(tan_v * aspect * visible))
    d = margin * radius / np.sin(half)
    return centre + d * np.array([0.0, -1.0, -1.0]) / np.sqrt(2.0), centre


def trajectory_points(seq: Sequence, n_frames: int = POINT_FRAMES,
                      max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(``[N, 3]`` world points, ``[N, 3]`` uint8 colours, the frame indices used) of the
    depth of ``n_frames`` frames evenly spread over ``seq``, ``N <= max_points`` (each
    frame's share subsampled on a regular pixel grid, ``depth_points``); frames without
    a finite pose are skipped."""
    idx = sorted({int(round(i)) for i in np.linspace(0, len(seq) - 1, min(n_frames, len(seq)))})
    idx = [i for i in idx if np.isfinite(seq.poses[i]).all()]
    pts, cols = [], []
    for i in idx:
        p, c = depth_points(seq[i], max_points // max(1, len(idx)))
        T = seq.poses[i]
        pts.append(p @ T[:3, :3].T + T[:3, 3])
        cols.append(c)
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), []
    return np.concatenate(pts), np.concatenate(cols), idx


class Trajectory:
    """The trajectory nodes of one server (module docstring).

    Args:
        server: the viser server.
        seq: the sequence whose cameras are drawn.
        on_click: called with the frame index of a clicked camera.
    """

    def __init__(self, server, seq: Sequence, on_click: Callable[[int], None] | None = None):
        self.server, self.seq, self.on_click = server, seq, on_click
        self.nodes: dict[str, Any] = {}
        self.cameras: dict[int, Any] = {}  # frame index -> its frustum
        self.picked: int | None = None
        poses = seq.poses
        ok = np.isfinite(poses).all(axis=(1, 2))
        centres = poses[ok, :3, 3]
        extent = float(np.ptp(centres, axis=0).max()) if len(centres) > 1 else 1.0
        self.scale = max(0.02, 0.025 * extent)  # small beside the trajectory, still clickable
        pts, cols, self.point_frames = trajectory_points(seq)
        fy = float(seq.K[1, 1])
        fov, aspect = 2 * np.arctan2(seq.height / 2, fy), seq.width / seq.height
        scene = server.scene
        with server.atomic():
            self.nodes[ROOT] = scene.add_frame(ROOT, show_axes=False)
            self.nodes[f"{ROOT}/points"] = scene.add_point_cloud(
                f"{ROOT}/points", pts.astype(np.float32), cols, point_size=0.2 * self.scale,
                point_shape="square", point_shading="flat")
            for i in np.flatnonzero(ok):
                wxyz, pos = pose_to_viser(poses[i])
                h = scene.add_camera_frustum(f"{ROOT}/cam/{i}", fov=fov, aspect=aspect, scale=self.scale,
                                             color=COLOURS["camera"], wxyz=wxyz, position=pos, thickness=1.5,
                                             thickness_units="screen")
                h.on_click(lambda event, i=int(i): self._clicked(i))
                self.cameras[int(i)] = h
        self.anchor(poses[int(np.flatnonzero(ok)[0])] if ok.any() else np.eye(4))
        if len(centres):  # the first screen: the whole trajectory in the visible part of the window
            T = invert_pose(poses[int(np.flatnonzero(ok)[0])])
            position, look_at = frame_view(centres @ T[:3, :3].T + T[:3, 3])
            server.initial_camera.position = tuple(position)
            server.initial_camera.look_at = tuple(look_at)
            server.initial_camera.up = (0.0, -1.0, 0.0)

    def _clicked(self, i: int) -> None:
        if self.on_click is not None:
            self.on_click(i)

    def anchor(self, T_world_anchor: np.ndarray) -> None:  # [4, 4]
        """Show the trajectory as seen from the camera ``T_world_anchor`` (the shown
        pair's reference: the frame of the app's other nodes)."""
        h = self.nodes[ROOT]
        h.wxyz, h.position = pose_to_viser(invert_pose(np.asarray(T_world_anchor, np.float64)))

    def T_anchor_world(self) -> np.ndarray:  # [4, 4]
        """The pose of ``/trajectory``: world points to the anchor camera's frame."""
        from nerfels_viz.viser_app.scene import viser_to_pose

        h = self.nodes[ROOT]
        return viser_to_pose(h.wxyz, h.position)

    def pick(self, i: int | None) -> None:
        """Mark camera ``i`` as the picked reference (None: no mark)."""
        if self.picked is not None and self.picked in self.cameras:
            self.cameras[self.picked].color = COLOURS["camera"]
        self.picked = i
        if i is not None:
            self.cameras[i].color = COLOURS["picked"]

    def set_visible(self, visible: bool) -> None:
        self.nodes[ROOT].visible = bool(visible)


__all__ = ["Trajectory", "trajectory_points", "frame_view", "ROOT", "POINT_FRAMES", "MAX_POINTS"]
