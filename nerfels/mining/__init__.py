"""Mining Nerfels: 3D keypoints from ground-truth depth and poses, canonical frames, crops.

    from nerfels.mining import MiningConfig, mine_dataset, MinedSet
    mined, reused = mine_dataset("../shared/data/hololens-000", "mined/hololens", MiningConfig(), max_frames=60)
    mined.summary()                      # "178 Nerfels, 1197 crops of 32x32 (238 held out), r_s = 0.3 m, t_f = 3"
    i = mined.crops_of(0, "train")       # crop rows of Nerfel 0 used for training
    mined.rgb[i], mined.K_crop[i], mined.T_nerfel_cam[i]
    MinedSet.load("mined/hololens")      # .npz + .json written by mine_dataset / save

See :mod:`nerfels.mining.mine` for the stages and :class:`MiningConfig` for the settings; the
canonical frames and crops it computes are ``nerfels.render.canonical`` and
``nerfels.render.crops`` (the inversion crops a query the same way).
"""

from nerfels.mining.mine import (MINING_VERSION, MinedSet, MiningConfig, config_hash, mine, mine_dataset, mined_paths,
                                 replace_crops, split_observations)
from nerfels.mining.tracks import (AssociationConfig, TrackSelection, TrackSelectionConfig, Tracks, associate,
                                   select_tracks)

__all__ = [
    "MINING_VERSION", "MinedSet", "MiningConfig", "config_hash", "mine",
    "mine_dataset", "mined_paths", "replace_crops", "split_observations", "AssociationConfig", "TrackSelection", "TrackSelectionConfig",
    "Tracks", "associate", "select_tracks",
]
