"""Pose from matches: lift reference keypoints with depth, then PnP + RANSAC.

    lifted = lift_keypoints(matches.xy_ref, ref.depth, ref.K, LiftConfig())
    result = estimate_pnp(lifted.points[lifted.valid], matches.xy_query[lifted.valid],
                          query.K, query.width, query.height, PnPConfig(ransac_px=4.0))
    result.T_query_ref  # [4, 4] or None with result.reason when result.status == "failed"
"""

from nerfels.pose.lift import LiftConfig, LiftedPoints, lift_keypoints
from nerfels.pose.pnp import PnPConfig, PnPResult, estimate_pnp, reprojection_errors

__all__ = [
    "LiftConfig",
    "LiftedPoints",
    "lift_keypoints",
    "PnPConfig",
    "PnPResult",
    "estimate_pnp",
    "reprojection_errors",
]
