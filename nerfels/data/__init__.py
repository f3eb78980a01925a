"""RGB-D sequences: typed frames, readers for common formats, pairs, synthetic scenes.

    from nerfels.data import open_sequence
    seq = open_sequence("../shared/data/7scenes-redkitchen")   # format detected
    frame = seq[0]                  # Frame: rgb [H, W, 3] uint8, depth [H, W] metres, K, T_world_cam
"""

from nerfels.data.frame import Frame, Sequence
from nerfels.data.readers import FORMATS, detect_format, open_sequence

__all__ = ["FORMATS", "Frame", "Sequence", "detect_format", "open_sequence"]
