"""Pose refinement: keypoint selection, patch models and the joint PnP + photometric
optimisation of the paper's Eq. 3, with typed observer events.

    from nerfels.solve import JointConfig, PlanarPatches, SelectionConfig, image_tensor, refine_pose, select_keypoints
    sel = select_keypoints(xy_ref, scores, inliers, W, H, SelectionConfig())          # [<= 6] indices
    model = PlanarPatches(image_tensor(ref.rgb), xy_ref[sel], depth[sel], cam_ref, cam_query)
    res = refine_pose(T_pnp, X_inliers, xy_query_inliers, cam_query, image_tensor(query.rgb), model,
                      JointConfig.preset("paper-real"), observers=[Recorder()])
    res.T_query_ref, res.loss_initial, res.loss_final

Names are resolved lazily (PEP 562), so importing ``nerfels.solve.selection`` or
``nerfels.solve.events`` does not import torch.
"""

import importlib

_EXPORTS = {
    "HEAVY_FIELDS": "events", "Emitter": "events", "Observer": "events", "PatchImages": "events",
    "Recorder": "events", "StageEnd": "events", "StageStart": "events", "StepState": "events",
    "SelectionConfig": "selection", "select_keypoints": "selection",
    "JointConfig": "joint", "JointOptimizer": "joint", "JointResult": "joint", "refine_pose": "joint",
    "robust_loss": "joint",
    "ColourPatches": "patches", "PatchModel": "patches", "PatchPrediction": "patches", "PlanarPatches": "patches",
    "image_tensor": "patches", "sample_bilinear": "patches",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
