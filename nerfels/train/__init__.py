"""Training the Nerfel decoder and codes as an auto-decoder (paper, section 4, Eq. 1).

    from nerfels.mining import MinedSet
    from nerfels.train import AutoDecoder, RaySet, TrainConfig, fit, save_checkpoint, load_model, validate

    mined = MinedSet.load("mined/scene")
    config = TrainConfig.preset("cpu", iters=5000)
    trainer = AutoDecoder(config, mined.n_nerfels)
    fit(trainer, RaySet.from_mined(mined))
    save_checkpoint("model.pt", trainer, mined.T_world_nerfel, mined.radius)
    model = load_model("model.pt")                     # decoder, codes, T_world_nerfel, config
    print(validate(model.decoder, model.latents, mined, model.render_config).summary())

``nerfels train`` (``nerfels/cli/train.py``) drives all of it, with checkpoints,
``--resume``, ``model.json``, a t-SNE plot and the footprint report.
"""

from nerfels.train.autodecoder import (AutoDecoder, Batch, FitResult, NerfelModel, RaySet, StepStats, StopTraining,
                                       TrainConfig, crop_rays, draw_batch, fit, learning_rate, pass_loss,
                                       project_codes_, render_crops)
from nerfels.train.checkpoint import (Checkpoint, load_checkpoint, load_model, model_on, resume_trainer,
                                      save_checkpoint)
from nerfels.train.validate import (ValidationReport, mean_colour_psnr, nearest_train_crops, plane_homography,
                                    planar_prediction, validate, validation_rows)

__all__ = [
    "AutoDecoder", "Batch", "FitResult", "NerfelModel", "RaySet", "StepStats", "StopTraining", "TrainConfig",
    "crop_rays", "draw_batch", "fit", "learning_rate", "pass_loss",
    "project_codes_", "render_crops", "Checkpoint", "load_checkpoint", "load_model", "model_on", "resume_trainer",
    "save_checkpoint", "ValidationReport", "mean_colour_psnr", "nearest_train_crops", "plane_homography",
    "planar_prediction", "validate", "validation_rows",
]
