"""The viser app's 3D scene: a pair's static nodes and the nodes that follow the step.

The scene lives in the **reference camera frame** (OpenCV axes, so the scene's up is
``-y``), the frame the solver works in; the reference camera sits at the origin and a
query camera at ``inv(T_query_ref)``.  Nodes (``SCENE_NODES``; ``Scene.nodes`` maps each
name to its viser handle):

- ``/world/points``: the reference depth as a coloured point cloud (subsampled);
- ``/world/ref``, ``/world/query_gt``: camera frustums with their images (the
  ground-truth query only where the sequence has poses);
- ``/world/query_init``: the initial (PnP) pose of the current run, no image;
- ``/world/query_est``: the estimated query camera at the selected step, with the
  query image;
- ``/world/query_drag``: a transform gizmo, with a child frustum ``/world/query_drag/camera``,
  to drag an initial pose (``gizmo_pose``; a run "from the gizmo" starts there,
  ``nerfels.pipeline.MethodSpec.T_query_ref_init``);
- ``/world/nerfels/<i>``: Nerfel ``i``'s sphere at its pose at the selected step;
- ``/world/hypotheses``: the centres of the current inversion's hypotheses;
- ``/world/compare/<method>``: a compared run's estimate (``query_frustum``, owned by
  ``panels.compare``, not in ``Scene.nodes``).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import viser
import viser.transforms as vtf

from nerfels.geometry.numpy_ops import invert_pose
from nerfels.pipeline import Pair
from nerfels_viz.rerun_sink import depth_points
from nerfels_viz.viser_app.state import Timeline

SCENE_NODES = ("/world/points", "/world/ref", "/world/query_gt", "/world/query_init", "/world/query_est",
               "/world/query_drag", "/world/query_drag/camera", "/world/nerfels/<i>", "/world/hypotheses",
               "/world/compare/<method>")
"""The documented scene node names (module docstring); ``<i>`` is a Nerfel index."""

COLOURS = {"ref": (80, 160, 255), "query_gt": (60, 200, 60), "query_init": (200, 60, 200),
           "query_est": (255, 140, 0), "drag": (230, 230, 40), "nerfel": (255, 200, 0)}
MAX_POINTS = 20000
FRUSTUM_IMAGE_WIDTH = 160
_NERFELS = "/world/nerfels/"


def pose_to_viser(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # [4, 4] -> ([4] wxyz, [3] position)
    """(``wxyz``, ``position``) of a pose ``T_parent_node`` for a viser scene node."""
    T = np.asarray(T, np.float64)
    return vtf.SO3.from_matrix(T[:3, :3]).wxyz, T[:3, 3].copy()


def viser_to_pose(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:  # -> [4, 4]
    """The ``[4, 4]`` pose of a viser node's ``wxyz`` / ``position``."""
    T = np.eye(4)
    T[:3, :3] = vtf.SO3(np.asarray(wxyz, np.float64)).as_matrix()
    T[:3, 3] = position
    return T


def _small(rgb: np.ndarray, width: int = FRUSTUM_IMAGE_WIDTH) -> np.ndarray:
    """``rgb`` subsampled by an integer stride to at most ``width`` columns (bandwidth)."""
    s = max(1, int(np.ceil(rgb.shape[1] / width)))
    return np.ascontiguousarray(rgb[::s, ::s])


class Scene:
    """The scene nodes of one server (module docstring).

    Args:
        server: the viser server whose scene this is.
        radius: the Nerfel sphere radius (metres; the model's), or None for a size
            that reads at the pair's scale.
        on_drag: called with the gizmo's ``[4, 4]`` ``T_ref_query`` when a drag ends.
    """

    def __init__(self, server: viser.ViserServer, radius: float | None = None,
                 on_drag: Callable[[np.ndarray], None] | None = None):
        self.server, self.radius, self.on_drag = server, radius, on_drag
        self.nodes: dict[str, Any] = {}
        self.pair: Pair | None = None
        self._default_radius = 0.05
        server.scene.set_up_direction("-y")  # OpenCV: y points down

    def show_pair(self, pair: Pair) -> None:
        """(Re)build the pair's static nodes; the step-dependent ones start hidden."""
        self.pair = pair
        scene, ref, query = self.server.scene, pair.ref, pair.query
        pts, cols = depth_points(ref, MAX_POINTS)
        depth = float(np.median(pts[:, 2])) if len(pts) else 1.0
        s = self._frustum_scale = 0.12 * depth
        self._default_radius = 0.05 * depth  # without a model: a size that reads at this scene's scale
        for name in [n for n in self.nodes if n.startswith(_NERFELS)]:
            self.nodes.pop(name).remove()
        with self.server.atomic():
            self.nodes["/world/points"] = scene.add_point_cloud("/world/points", pts.astype(np.float32), cols,
                                                                point_size=self._point_size(len(pts), depth),
                                                                point_shape="square", point_shading="flat")
            self._frustum("/world/ref", ref, np.eye(4), COLOURS["ref"], True, s)
            gt = pair.T_query_ref_gt
            self._frustum("/world/query_gt", query, None if gt is None else invert_pose(gt), COLOURS["query_gt"],
                          True, s)
            self._frustum("/world/query_init", query, None, COLOURS["query_init"], False, s)
            self._frustum("/world/query_est", query, None, COLOURS["query_est"], True, s)
            self.nodes["/world/query_drag"] = g = scene.add_transform_controls("/world/query_drag", scale=0.8 * s,
                                                                              depth_test=False)
            self._frustum("/world/query_drag/camera", query, np.eye(4), COLOURS["drag"], False, 0.8 * s)
            self.nodes["/world/hypotheses"] = scene.add_point_cloud(
                "/world/hypotheses", np.zeros((1, 3), np.float32), COLOURS["nerfel"], point_size=0.01 * depth,
                point_shape="circle", visible=False)
            self.server.initial_camera.position = (0.0, -0.35 * depth, -0.5 * depth)
            self.server.initial_camera.look_at = (0.0, 0.0, depth)
            self.server.initial_camera.up = (0.0, -1.0, 0.0)

        @g.on_update
        def _(event) -> None:
            if event.phase == "end" and self.on_drag is not None:
                self.on_drag(viser_to_pose(g.wxyz, g.position))

    def _frustum(self, name: str, frame, T_ref_cam: np.ndarray | None, colour, image: bool, scale: float):
        fy = float(frame.K[1, 1])
        wxyz, pos = pose_to_viser(np.eye(4) if T_ref_cam is None else T_ref_cam)
        self.nodes[name] = self.server.scene.add_camera_frustum(
            name, fov=2 * np.arctan2(frame.height / 2, fy), aspect=frame.width / frame.height, scale=scale,
            color=colour, image=_small(frame.rgb) if image else None, wxyz=wxyz, position=pos,
            visible=T_ref_cam is not None, thickness=2.0, thickness_units="screen")

    def query_frustum(self, name: str, colour) -> Any:
        """A new hidden query-camera frustum (no image) in ``colour`` at node ``name``,
        sized as the pair's; the caller places and removes it (it is not in ``nodes``)."""
        self._frustum(name, self.pair.query, None, colour, False, self._frustum_scale)
        return self.nodes.pop(name)

    def _point_size(self, n: int, depth: float) -> float:
        """World-unit point size that about tiles the reference view: the pixel footprint
        at the median depth times the subsampling stride."""
        ref = self.pair.ref
        stride = np.sqrt(ref.width * ref.height / max(1, n))
        return float(1.2 * stride * depth / ref.K[0, 0])

    def place_gizmo(self, T_query_ref: np.ndarray | None) -> None:  # [4, 4]
        """Put the gizmo at ``T_query_ref`` (hidden when None)."""
        h = self.nodes.get("/world/query_drag")
        if h is None:
            return
        h.visible = T_query_ref is not None
        if T_query_ref is not None:
            h.wxyz, h.position = pose_to_viser(invert_pose(T_query_ref))

    def gizmo_pose(self) -> np.ndarray:
        """``[4, 4]`` ``T_query_ref`` of the gizmo's current pose."""
        h = self.nodes["/world/query_drag"]
        return invert_pose(viser_to_pose(h.wxyz, h.position))

    def _nerfel_node(self, i: int):
        name = f"{_NERFELS}{i}"
        if name not in self.nodes:
            r = self.radius if self.radius is not None else self._default_radius
            self.nodes[name] = self.server.scene.add_icosphere(name, radius=r, color=COLOURS["nerfel"],
                                                               subdivisions=2, wireframe=True)
        return self.nodes[name]

    def hide_steps(self) -> None:
        """Hide every node that follows the step (no step to show)."""
        for name, h in self.nodes.items():
            if name in ("/world/query_est", "/world/query_init", "/world/hypotheses") or name.startswith(_NERFELS):
                h.visible = False

    def show_step(self, tl: Timeline, k: int) -> None:
        """Move the step-dependent nodes to global step ``k`` of ``tl`` (inside the
        caller's ``server.atomic()``)."""
        T = tl.pose_at(k)
        est = self.nodes["/world/query_est"]
        if T is not None and np.isfinite(T).all():
            est.wxyz, est.position = pose_to_viser(invert_pose(T))
            est.visible = True
        else:
            est.visible = False
        init = self.nodes["/world/query_init"]
        if tl.T_query_ref_init is not None:
            init.wxyz, init.position = pose_to_viser(invert_pose(tl.T_query_ref_init))
            init.visible = True
        poses = tl.nerfel_poses_at(k)
        for i, Tn in poses.items():
            h = self._nerfel_node(i)
            h.wxyz, h.position = pose_to_viser(Tn)
            h.visible = True
        for name, h in self.nodes.items():
            if name.startswith(_NERFELS) and int(name.rsplit("/", 1)[1]) not in poses:
                h.visible = False
        hyp = tl.hypotheses_at(k)
        hn = self.nodes["/world/hypotheses"]
        if hyp is not None:
            hn.points = hyp.astype(np.float32)
            hn.colors = np.tile(np.array(COLOURS["nerfel"], np.uint8), (len(hyp), 1))
            hn.visible = True
        else:
            hn.visible = False


__all__ = ["Scene", "SCENE_NODES", "COLOURS", "pose_to_viser", "viser_to_pose"]
