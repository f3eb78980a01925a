"""``model.pt``: the trained model and, for resuming, the optimiser state.

One ``torch.save`` dict (format ``FORMAT``, version ``VERSION``) with

* ``config``: ``TrainConfig.to_dict()`` (decoder and render settings included);
* ``decoder``: the decoder's state dict; ``codes [N, d_c]``; ``textures [N, R, R, 3]`` (textured decoders only); ``T_world_nerfel [N, 4, 4]``
  (a float64 tensor; files written before it was one hold a numpy array); ``radius``;
* ``trainer``: ``AutoDecoder.state_dict()`` (Adam moments, iteration, seconds, RNG
  states) so ``--resume`` continues the iteration count and the learning-rate schedule;
* ``mined_path``, ``history`` (``[(iter, seconds, val_psnr)]``) and ``meta``;
* ``frame_poses`` (trained with ``--frame-pose-lr`` only): the per-frame pose corrections,
  ``twist [F, 6]``, ``observed [F]``, ``frame_names`` and their ``convention``
  (``nerfels.train.frame_poses``; ``read_frame_poses`` reads them).

Writes are atomic (a temporary file in the same folder, then ``os.replace``), so an
interrupted run leaves the previous checkpoint intact.

Reads never run code from the file: models are downloaded and shared, and a pickle can
call anything (``os.system``) while it is read.  ``read_checkpoint_file`` uses
``torch.load(weights_only=True)``, which builds only tensors, numbers, strings, lists,
tuples and dicts, plus numeric numpy arrays (``NUMPY_ARRAY_GLOBALS``) for the files
written before ``T_world_nerfel`` was stored as a tensor; a file that asks for anything
else is refused with a ``DatasetError`` naming the file and the global it asked for.
"""

from __future__ import annotations

import io
import pickle
import re
import threading
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from nerfels.atomic import atomic_write
from nerfels.errors import DatasetError
from nerfels.render import NerfelDecoder
from nerfels.render.device import check_device, field_on
from nerfels.resources import model_file, shipped_names
from nerfels.train.autodecoder import AutoDecoder, NerfelModel, TrainConfig

FORMAT = "nerfels-model"
VERSION = 1

# What ``pickle`` needs to rebuild a numeric numpy array (numpy 2 and numpy 1 spellings
# of the reconstructor).  None of these runs code: ``_reconstruct`` makes an empty array
# of an allow-listed class (only ``ndarray`` is), ``dtype`` builds a dtype from its code,
# and only numeric dtype classes may take a state, so no object array gets built.
NUMPY_ARRAY_GLOBALS = [
    np.ndarray, np.dtype,
    (np._core.multiarray._reconstruct, "numpy._core.multiarray._reconstruct"),
    (np._core.multiarray._reconstruct, "numpy.core.multiarray._reconstruct"),
    *sorted({type(np.dtype(c)) for c in "?bBhHiIlLqQefdFD"}, key=lambda t: t.__name__),
]
# ``torch.serialization.safe_globals`` edits one process-wide list; loads in several
# threads (the viewer's worker) take turns so one cannot drop another's entries.
_LOAD_LOCK = threading.Lock()


def _one_line(exc: BaseException) -> str:
    """``Type: first line of the message`` (torch's messages run over many lines)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def _reader_reason(exc: pickle.UnpicklingError) -> tuple[str, bool]:
    """Why torch's weights-only reader stopped, in a few words, and whether it refused
    something the file asked for (a global, or building a type it does not allow) rather
    than failing to parse the file (not a pickle, or an opcode it does not read)."""
    text = str(exc)
    found = re.search(r"GLOBAL (\S+)", text)
    if found:
        return f"it asks for the Python global {found.group(1)}", True
    after = text.split("WeightsUnpickler error:", 1)[-1]
    reason = next((ln.strip() for ln in after.splitlines() if ln.strip()), "") or _one_line(exc)
    return reason, bool(re.match(r"(Can only|Trying to)", reason))


def safe_torch_load(path: str | Path) -> Any:
    """``torch.load(path)`` that cannot run code from the file (module docstring).

    ``DatasetError`` naming ``path`` when torch's weights-only reader refuses the file
    (naming the global it asked for) or the file cannot be read.
    """
    try:
        with _LOAD_LOCK, torch.serialization.safe_globals(NUMPY_ARRAY_GLOBALS), warnings.catch_warnings():
            # a pickle newer than torch's protocol 2 is read or refused all the same; the
            # warning about it would be a second line under a one-line error
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        reason, refused = _reader_reason(exc)
        if not refused:
            raise DatasetError(path, f"could not be read as a torch checkpoint (UnpicklingError: {reason})") from None
        raise DatasetError(path, f"refused by the weights-only reader ({reason}): a model file holds only "
                                 "tensors, numbers, strings and numeric arrays, and anything else could run code when "
                                 "read (use a file you trust, or retrain)") from None
    except Exception as exc:  # torch raises many types for a corrupt file
        raise DatasetError(path, f"could not be read as a torch checkpoint ({_one_line(exc)})") from None


def write_checkpoint_file(path: str | Path, blob: Mapping[str, Any]) -> Path:
    """``torch.save`` ``blob`` to ``path`` atomically (``nerfels.atomic``: an interrupted
    write leaves the previous file intact), creating the folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Serialised in memory first: torch's zip writer turns a failed write (a full disk)
    # into a RuntimeError ("unexpected pos ..."); a plain write raises the OSError
    # (ENOSPC) that names the file.
    buf = io.BytesIO()
    torch.save(blob, buf)
    with atomic_write(path, "wb") as f:
        f.write(buf.getbuffer())
    return path


def read_checkpoint_file(path: str | Path, format: str, version: int, kind: str, missing_hint: str,
                         hints: Mapping[str, str] | None = None) -> dict:
    """The dict in ``path`` (read by :func:`safe_torch_load`: no code from the file runs),
    checked to be ``format`` at ``version``.

    ``DatasetError`` naming the file when it is missing (``missing_hint`` says how to make
    one), unreadable, another format (``hints[found_format]`` is appended, e.g. which
    method reads it) or another version; ``kind`` names the file in the messages.
    """
    path = Path(path)
    if path.is_dir():
        raise DatasetError(path, f"is a folder, expected a {kind} file")
    if not path.is_file():
        raise DatasetError(path, f"{kind} file is missing ({missing_hint})")
    blob = safe_torch_load(path)
    if not isinstance(blob, dict) or blob.get("format") != format:
        found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        hint = (hints or {}).get(found, "")
        raise DatasetError(path, f"is not a {kind} (expected format {format!r}, found {found!r}){hint}")
    if blob.get("version") != version:
        raise DatasetError(path, f"has {kind} format version {blob.get('version')}, this code reads {version}")
    return blob


class TrainedCounters:
    """``iteration``, ``seconds`` and the resume time limit of a checkpoint dataclass with
    ``trainer_state`` (None when it was saved without one), ``meta`` and ``path`` (the
    file it was read from, for messages) fields."""

    @property
    def iteration(self) -> int:
        return int(self.trainer_state["iteration"]) if self.trainer_state else int(self.meta.get("iteration", 0))

    @property
    def seconds(self) -> float:
        return float(self.trainer_state["seconds"]) if self.trainer_state else float(self.meta.get("seconds", 0.0))

    def resume_max_seconds(self, max_seconds: float | None, file: str) -> float | None:
        """The time limit of a resumed run: ``max_seconds``, else the stored one;
        DatasetError naming ``path`` (else ``file``) when there is no trainer state to
        resume from."""
        if self.trainer_state is None:
            raise DatasetError(self.path or file, "holds no trainer state to resume from")
        return max_seconds if max_seconds is not None else self.trainer_state.get("max_seconds")

    def restore(self, trainer: Any, file: str) -> Any:
        """``trainer.load_state_dict(trainer_state)``; a state that does not fit (another
        network, missing keys) is a DatasetError naming ``path`` (else ``file``)."""
        try:
            trainer.load_state_dict(self.trainer_state)
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            raise DatasetError(self.path or file, f"trainer state cannot be restored ({_one_line(exc)})") from None
        return trainer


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
    path: str | None = None
    textures: torch.Tensor | None = None  # [N, R, R, 3] of a textured decoder
    frame_poses: Mapping[str, Any] | None = None  # the per-frame pose corrections (nerfels.train.frame_poses)

    def model(self) -> NerfelModel:
        """The frozen model (decoder in eval mode, no gradients); DatasetError naming the
        file when the weights do not fit the stored config."""
        decoder = NerfelDecoder(self.config.decoder)
        try:
            decoder.load_state_dict(self.decoder_state)
        except RuntimeError as exc:
            raise DatasetError(self.path or "model.pt", f"weights do not match the stored config ({_one_line(exc)})") \
                from None
        decoder.eval().requires_grad_(False)
        return NerfelModel(decoder=decoder, codes=self.codes.clone(),
                           T_world_nerfel=torch.as_tensor(self.T_world_nerfel, dtype=torch.float64),
                           config=self.config, radius=self.radius, mined_path=self.mined_path,
                           iteration=self.iteration, seconds=self.seconds,
                           meta={**self.meta, "history": list(self.history)},
                           textures=None if self.textures is None else self.textures.clone())


def save_checkpoint(path: str | Path, trainer: AutoDecoder, T_world_nerfel: np.ndarray, radius: float, *,
                    mined_path: str | None = None, history: list | None = None,
                    meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``path`` atomically from the trainer's current state; returns the path.

    Replaces ``path``: its purpose is the run's own checkpoint, written again every
    ``--checkpoint-every`` steps (``nerfels train`` refuses an existing ``--out`` without
    ``--resume`` or ``--overwrite`` before the first)."""
    return write_checkpoint_file(path, _checkpoint_blob(trainer, T_world_nerfel, radius, mined_path=mined_path,
                                                        history=history, meta=meta))


def _checkpoint_blob(trainer: AutoDecoder, T_world_nerfel: np.ndarray, radius: float, *,
                     mined_path: str | None = None, history: list | None = None,
                     meta: Mapping[str, Any] | None = None) -> dict:
    state = trainer.state_dict()
    blob = {
        "format": FORMAT, "version": VERSION, "config": trainer.config.to_dict(),
        "decoder": {k: v.detach().cpu() for k, v in state["decoder"].items()},
        # a tensor, not an ndarray: the file then needs no allow-listed global to read
        "codes": state["codes"], "T_world_nerfel": torch.as_tensor(np.asarray(T_world_nerfel, np.float64)),
        "radius": float(radius),
        **({"textures": state["textures"]} if "textures" in state else {}),
        "trainer": state, "mined_path": None if mined_path is None else str(mined_path),
        "history": [list(h) for h in (history or [])],
        "meta": {**dict(meta or {}), "iteration": trainer.iteration, "seconds": trainer.seconds},
    }
    if getattr(trainer, "frame_poses", None) is not None:
        blob["frame_poses"] = trainer.frame_poses.to_data()
    return blob


REPORT_ID = "report_id"  # model.pt's meta key and model.json's field: the id the pair shares


def report_path(path: str | Path) -> Path:
    """The report beside a model file: ``model.pt`` -> ``model.json``."""
    return Path(path).with_suffix(".json")


def save_model_and_report(path: str | Path, trainer: AutoDecoder, T_world_nerfel: np.ndarray, radius: float,
                          report: Mapping[str, Any], *, mined_path: str | None = None, history: list | None = None,
                          meta: Mapping[str, Any] | None = None) -> tuple[Path, Path]:
    """The end of a training: ``model.pt`` and its report ``model.json`` written as a pair
    (``nerfels.atomic.atomic_write_files``: both written to temporaries, then renamed,
    the model first), both holding one new id (``meta[REPORT_ID]``, ``report[REPORT_ID]``).
    A write that fails (a full disk) leaves both files as they were; a run stopped
    between the two renames leaves a pair whose ids differ, which :func:`load_model`
    refuses (:func:`report_mismatch`).  Returns both paths."""
    blob = _checkpoint_blob(trainer, T_world_nerfel, radius, mined_path=mined_path, history=history, meta=meta)
    return write_blob_and_report(path, blob, report)


def write_blob_and_report(path: str | Path, blob: Mapping[str, Any], report: Mapping[str, Any]) -> tuple[Path, Path]:
    """A checkpoint ``blob`` at ``path`` and its report beside it (:func:`report_path`) as
    one pair, both holding one new id (``blob["meta"][REPORT_ID]``, ``report[REPORT_ID]``),
    written by ``nerfels.atomic.atomic_write_files``, the checkpoint first: ``model.pt`` /
    ``model.json`` (:func:`save_model_and_report`) and ``scene_nerf.pt`` / ``scene_nerf.json``
    (``train.scene.save_scene_nerf_and_report``).  Returns both paths."""
    import uuid

    from nerfels.atomic import atomic_write_files
    from nerfels.jsonio import dumps

    path, js = Path(path), report_path(path)
    mark = uuid.uuid4().hex
    blob = {**dict(blob), "meta": {**dict(blob.get("meta") or {}), REPORT_ID: mark}}
    text = dumps({**dict(report), REPORT_ID: mark}, indent=2) + "\n"  # made first: a value JSON refuses writes nothing
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(blob, buf)
    atomic_write_files([(path, bytes(buf.getbuffer())), (js, text.encode("utf-8"))])
    return path, js


def _report_id(path: str | Path) -> Any:
    """The id in the report beside the model file ``path``; None when the report has none,
    is missing or cannot be read (``train-many`` calls an unreadable report a failed
    scene; the loader does not judge a report it cannot read)."""
    import json

    try:
        report = json.loads(report_path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return report.get(REPORT_ID) if isinstance(report, dict) else None


RESUME_COMMANDS = {FORMAT: "nerfels train", "nerfels-scene-nerf": "nerfels train-scene"}  # by checkpoint format


def report_mismatch(path: str | Path, meta: Mapping[str, Any], command: str = "nerfels train") -> str | None:
    """Why the report beside the model file ``path`` (whose meta is ``meta``) is not that
    model's (words to follow the report's path), or None when it is.  Only a report with
    an id is checked: one from before the ids (``model.json`` before session 9,
    ``scene_nerf.json`` before session 10) and a model copied without its report pass.
    A checkpoint written during training carries no id, so a report with one beside it is
    another run's: a training stopped (or whose last write failed) before it wrote its
    pair; ``command`` (``nerfels train`` or ``train-scene``) is the one to finish it with."""
    found, claimed = _report_id(path), meta.get(REPORT_ID)
    if found is None or found == claimed:
        return None
    name = Path(path).name
    which = (f"{name} is a checkpoint of a training that did not write its report" if claimed is None
             else f"{name} holds report id {claimed}, the report {found}")
    return (f"is not the report of {name} ({which}; the training stopped before, or between, writing "
            f"the two: finish it with `{command} --resume`, or remove {report_path(path).name})")


def file_report_mismatch(path: str | Path) -> str | None:
    """:func:`report_mismatch` for the model file ``path`` of any checkpoint format with a
    ``meta`` dict, read (safely) only when its report has an id to compare; a model that
    cannot be read beside such a report is a mismatch too."""
    if _report_id(path) is None:
        return None
    try:
        blob = safe_torch_load(path)
    except DatasetError as exc:
        return f"is beside an unreadable {Path(path).name} ({exc.problem})"
    meta = blob.get("meta") if isinstance(blob, dict) else None
    command = RESUME_COMMANDS.get(blob.get("format") if isinstance(blob, dict) else None, "nerfels train")
    return report_mismatch(path, meta if isinstance(meta, dict) else {}, command)


def load_checkpoint(path: str | Path, missing_hint: str = "train one with `nerfels train`") -> Checkpoint:
    """Read a ``model.pt`` written by :func:`save_checkpoint` (or before it stored
    ``T_world_nerfel`` as a tensor); DatasetError naming the file if it is missing, unsafe
    or malformed."""
    blob = read_checkpoint_file(path, FORMAT, VERSION, "nerfels model", missing_hint)
    try:
        codes, T = blob["codes"], np.asarray(blob["T_world_nerfel"], np.float64)
        if not (isinstance(codes, torch.Tensor) and codes.ndim == 2 and T.shape == (codes.shape[0], 4, 4)):
            raise ValueError(f"codes [N, d_c] and T_world_nerfel [N, 4, 4] expected, found "
                             f"{tuple(getattr(codes, 'shape', ()))} and {T.shape}")
        config = TrainConfig.from_dict(blob["config"])
        textures = blob.get("textures")
        R = config.decoder.texture_res
        if R and not (isinstance(textures, torch.Tensor) and tuple(textures.shape) == (codes.shape[0], R, R, 3)):
            raise ValueError(f"a textured decoder needs textures [{codes.shape[0]}, {R}, {R}, 3], found "
                             f"{tuple(getattr(textures, 'shape', ())) or None}")
        trainer = blob.get("trainer")
        if not (trainer is None or isinstance(trainer, dict)) or not isinstance(blob["decoder"], dict):
            raise ValueError("decoder and trainer states must be dicts")
        return Checkpoint(config=config, decoder_state=blob["decoder"], codes=codes, textures=textures if R else None,
                          T_world_nerfel=T, radius=float(blob["radius"]), trainer_state=trainer,
                          mined_path=blob.get("mined_path"), history=[tuple(h) for h in blob.get("history", [])],
                          meta=blob.get("meta", {}), path=str(path), frame_poses=blob.get("frame_poses"))
    except (KeyError, TypeError, ValueError) as exc:  # ConfigError (a config field) is a ValueError
        raise DatasetError(path, f"nerfels model file is incomplete or malformed ({_one_line(exc)})") from None


def model_on(model: NerfelModel, device: str | torch.device) -> NerfelModel:
    """``model`` for test-time use with its decoder evaluated on ``device``
    (``nerfels.render.device.field_on``: behind a ``DeviceField`` unless on the CPU) and
    its codes, textures and frames on the CPU, where the inversion, the baking, the patch
    models and the reports build their tensors; ``model`` itself on the CPU.  ConfigError
    naming the device when this torch cannot use it."""
    decoder = field_on(model.decoder, device)
    if decoder is model.decoder and model.codes.device.type == "cpu":
        return model
    return replace(model, decoder=decoder, codes=model.codes.cpu(), T_world_nerfel=model.T_world_nerfel.cpu(),
                   textures=None if model.textures is None else model.textures.cpu())


def load_model(path: str | Path, device: str | torch.device = "cpu") -> NerfelModel:
    """The trained model in ``path`` (``model.pt``, or a shipped model's name:
    ``nerfels.resources.model_file``), ready to render: one call.  With
    ``device`` its decoder is evaluated there (:func:`model_on`); the device is checked
    before the file is read."""
    check_device(device)
    path = model_file(path)  # a shipped model's name: its file
    ckpt = load_checkpoint(path, f"train one with `nerfels train`, or name a shipped model: {shipped_names()}")
    problem = report_mismatch(path, ckpt.meta)
    if problem is not None:
        raise DatasetError(report_path(path), problem)
    return model_on(ckpt.model(), device)


def resume_trainer(checkpoint: Checkpoint, *, device: str | torch.device = "cpu",
                   max_seconds: float | None = None) -> AutoDecoder:
    """A trainer restored from ``checkpoint`` (optimiser moments, iteration, RNG states)."""
    trainer = AutoDecoder(checkpoint.config, int(checkpoint.codes.shape[0]), device=device,
                          max_seconds=checkpoint.resume_max_seconds(max_seconds, "model.pt"))
    return checkpoint.restore(trainer, "model.pt")
