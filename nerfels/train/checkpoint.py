"""``model.pt``: the trained model and, for resuming, the optimiser state.

One ``torch.save`` dict (format ``FORMAT``, version ``VERSION``) with

* ``config``: ``TrainConfig.to_dict()`` (decoder and render settings included);
* ``decoder``: the decoder's state dict; ``codes [N, d_c]``; ``T_world_nerfel [N, 4, 4]``
  (float64); ``radius``;
* ``trainer``: ``AutoDecoder.state_dict()`` (Adam moments, iteration, seconds, RNG
  states) so ``--resume`` continues the iteration count and the learning-rate schedule;
* ``mined_path``, ``history`` (``[(iter, seconds, val_psnr)]``) and ``meta``.

Writes are atomic (a temporary file in the same folder, then ``os.replace``), so an
interrupted run leaves the previous checkpoint intact.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from nerfels.atomic import atomic_write
from nerfels.errors import DatasetError
from nerfels.render import NerfelDecoder
from nerfels.train.autodecoder import AutoDecoder, NerfelModel, TrainConfig

FORMAT = "nerfels-model"
VERSION = 1


def write_checkpoint_file(path: str | Path, blob: Mapping[str, Any]) -> Path:
    """``torch.save`` ``blob`` to ``path`` atomically (``nerfels.atomic``: an interrupted
    write leaves the previous file intact), creating the folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as f:
        torch.save(blob, f)
    return path


def read_checkpoint_file(path: str | Path, format: str, version: int, kind: str, missing_hint: str,
                         hints: Mapping[str, str] | None = None) -> dict:
    """The dict in ``path``, checked to be ``format`` at ``version``.

    ``DatasetError`` naming the file when it is missing (``missing_hint`` says how to make
    one), unreadable, another format (``hints[found_format]`` is appended, e.g. which
    method reads it) or another version; ``kind`` names the file in the messages.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, f"{kind} file is missing ({missing_hint})")
    try:
        # numpy arrays and RNG states are stored too, so this is not weights_only
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise DatasetError(path, f"could not be read as a torch checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != format:
        found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        hint = (hints or {}).get(found, "")
        raise DatasetError(path, f"is not a {kind} (expected format {format!r}, found {found!r}){hint}")
    if blob.get("version") != version:
        raise DatasetError(path, f"has {kind} format version {blob.get('version')}, this code reads {version}")
    return blob


class TrainedCounters:
    """``iteration``, ``seconds`` and the resume time limit of a checkpoint dataclass with
    ``trainer_state`` (None when it was saved without one) and ``meta`` fields."""

    @property
    def iteration(self) -> int:
        return int(self.trainer_state["iteration"]) if self.trainer_state else int(self.meta.get("iteration", 0))

    @property
    def seconds(self) -> float:
        return float(self.trainer_state["seconds"]) if self.trainer_state else float(self.meta.get("seconds", 0.0))

    def resume_max_seconds(self, max_seconds: float | None, file: str) -> float | None:
        """The time limit of a resumed run: ``max_seconds``, else the stored one;
        DatasetError naming ``file`` when there is no trainer state to resume from."""
        if self.trainer_state is None:
            raise DatasetError(file, "holds no trainer state to resume from")
        return max_seconds if max_seconds is not None else self.trainer_state.get("max_seconds")


@dataclass(frozen=True, eq=False)
class Checkpoint(TrainedCounters):
    """Everything in a ``model.pt`` (module docstring)."""

    config: TrainConfig
    decoder_state: Mapping[str, torch.Tensor]
    codes: torch.Tensor  # [N, d_c]
    T_world_nerfel: np.ndarray  # [N, 4, 4]
    radius: float
    trainer_state: Mapping[str, Any] | None
    mined_path: str | None
    history: list = field(default_factory=list)
    meta: Mapping[str, Any] = field(default_factory=dict)

    def model(self) -> NerfelModel:
        """The frozen model (decoder in eval mode, no gradients)."""
        decoder = NerfelDecoder(self.config.decoder)
        decoder.load_state_dict(self.decoder_state)
        decoder.eval().requires_grad_(False)
        return NerfelModel(decoder=decoder, codes=self.codes.clone(),
                           T_world_nerfel=torch.as_tensor(self.T_world_nerfel, dtype=torch.float64),
                           config=self.config, radius=self.radius, mined_path=self.mined_path,
                           iteration=self.iteration, seconds=self.seconds,
                           meta={**self.meta, "history": list(self.history)})


def save_checkpoint(path: str | Path, trainer: AutoDecoder, T_world_nerfel: np.ndarray, radius: float, *,
                    mined_path: str | None = None, history: list | None = None,
                    meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``path`` atomically from the trainer's current state; returns the path."""
    state = trainer.state_dict()
    blob = {
        "format": FORMAT, "version": VERSION, "config": trainer.config.to_dict(),
        "decoder": {k: v.detach().cpu() for k, v in state["decoder"].items()},
        "codes": state["codes"], "T_world_nerfel": np.asarray(T_world_nerfel, np.float64), "radius": float(radius),
        "trainer": state, "mined_path": None if mined_path is None else str(mined_path),
        "history": [list(h) for h in (history or [])],
        "meta": {**dict(meta or {}), "iteration": trainer.iteration, "seconds": trainer.seconds},
    }
    return write_checkpoint_file(path, blob)


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a ``model.pt`` written by :func:`save_checkpoint`."""
    blob = read_checkpoint_file(path, FORMAT, VERSION, "nerfels model", "train one with `nerfels train`")
    return Checkpoint(config=TrainConfig.from_dict(blob["config"]), decoder_state=blob["decoder"],
                      codes=blob["codes"], T_world_nerfel=np.asarray(blob["T_world_nerfel"], np.float64),
                      radius=float(blob["radius"]), trainer_state=blob.get("trainer"),
                      mined_path=blob.get("mined_path"), history=[tuple(h) for h in blob.get("history", [])],
                      meta=blob.get("meta", {}))


def load_model(path: str | Path) -> NerfelModel:
    """The trained model in ``path`` (``model.pt``), ready to render: one call."""
    return load_checkpoint(path).model()


def resume_trainer(checkpoint: Checkpoint, *, device: str | torch.device = "cpu",
                   max_seconds: float | None = None) -> AutoDecoder:
    """A trainer restored from ``checkpoint`` (optimiser moments, iteration, RNG states)."""
    trainer = AutoDecoder(checkpoint.config, int(checkpoint.codes.shape[0]), device=device,
                          max_seconds=checkpoint.resume_max_seconds(max_seconds, "model.pt"))
    trainer.load_state_dict(checkpoint.trainer_state)
    return trainer
