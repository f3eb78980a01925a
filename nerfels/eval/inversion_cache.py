"""An opt-in on-disk store of inverted Nerfels, shared by evaluation runs.

The ``nerfels`` method spends most of a pair inverting its Nerfels (seconds each on a
CPU), and every run of it on the same pairs and model -- another refinement option,
solver, lambda, a resumed run -- inverts exactly the same ones again.  ``nerfels eval
--inversion-cache DIR`` (``run_evaluation(..., inversion_cache=DIR)``) builds the method
with an ``nerfels.methods.memo.InversionMemo`` backed by an ``InversionCache``: the
first inversion of a Nerfel writes ``DIR/<key>.npz``, later runs read it back.

The key is ``nerfels.solve.inversion.inversion_key``: the SHA-256 of the reference
crop's content, the inversion config (seed included), the up vector, the model's state
digest (``nerfels.methods.memo.model_digest``) and ``MEMO_VERSION``, so any change of
the frame, the keypoint, the config or the model misses.  A file holds plain arrays
and one JSON string (``np.load(..., allow_pickle=False)``: nothing in it runs) with
``format``, ``version`` and ``key``; a file whose format, version or key disagrees
with what it is read for, or that cannot be read, is a miss and is rewritten, never
used.  Files are written atomically (``nerfels.atomic``), so concurrent workers
inverting the same Nerfel cannot leave a torn file.

A stored Nerfel is the fresh result bit for bit (float32 code and texture, float64
poses); one computed with another torch thread count could differ from a fresh one in
the last bits of its reductions, so runs meant to be compared bit for bit use one
``--threads``.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nerfels.atomic import atomic_write
from nerfels.jsonio import dumps
from nerfels.methods.memo import check_cache_root
from nerfels.solve.inversion import MEMO_VERSION, InversionResult

FORMAT = "nerfels.inversion"

# The result's array fields (a tensor field comes back as a tensor of the stored dtype).
_TENSORS = ("code", "T_cam_nerfel", "T_cam_nerfel_init", "texture")
_ARRAYS = ("loss_history", "hypothesis_losses")
_SCALARS = ("photometric_error", "alpha_error", "loss_final", "hypothesis", "nearest_code", "nearest_cosine",
            "nearest_l2", "normal_error_deg", "translation_error", "rotation_error_deg", "n_inside", "n_free",
            "seconds", "photometric_error_base")


class InversionCache:
    """A folder of inverted Nerfels (module docstring); the ``store`` of an ``InversionMemo``.

    Attributes:
        root: the folder (created on first write).
        hits, misses, refused: reads that found a usable file / found none / found one
            of another format, version or key (counted as a miss too).
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.check_root(self.root, writable=False)
        self.hits = self.misses = self.refused = 0

    @staticmethod
    def check_root(root: str | Path, writable: bool = True) -> None:
        """``methods.memo.check_cache_root`` of an inversion cache folder."""
        check_cache_root("inversion cache", root, writable)

    def path(self, key: str) -> Path:
        return self.root / f"{key}.npz"

    def load(self, key: str) -> InversionResult | None:
        """The result stored under ``key``, or None (no file, unreadable, or not this key's)."""
        p = self.path(key)
        if not p.is_file():
            self.misses += 1
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in (*_TENSORS, *_ARRAYS) if k in z.files}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # torn or foreign: recompute
            self.misses += 1
            self.refused += 1
            return None
        if (meta.get("format") != FORMAT or meta.get("version") != MEMO_VERSION or meta.get("key") != key
                or not set(_TENSORS[:3]) <= set(arrays) or not set(_ARRAYS) <= set(arrays)):
            self.misses += 1
            self.refused += 1
            return None
        fields: dict[str, Any] = {k: torch.from_numpy(arrays[k].copy()) for k in _TENSORS if k in arrays}
        fields.setdefault("texture", None)
        fields.update({k: arrays[k].copy() for k in _ARRAYS})
        fields.update({k: meta["scalars"].get(k) for k in _SCALARS})
        self.hits += 1
        return InversionResult(**fields)

    def save(self, key: str, result: InversionResult) -> Path:
        """Write ``result`` under ``key`` atomically; returns the file."""
        self.root.mkdir(parents=True, exist_ok=True)
        meta = dumps({"format": FORMAT, "version": MEMO_VERSION, "key": key,
                      "scalars": {k: getattr(result, k) for k in _SCALARS}})
        arrays = {k: getattr(result, k) for k in (*_TENSORS, *_ARRAYS) if getattr(result, k) is not None}
        arrays = {k: (v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v))
                  for k, v in arrays.items()}
        with atomic_write(self.path(key), "wb") as f:
            np.savez(f, meta=np.array(meta), **arrays)
        return self.path(key)


__all__ = ["FORMAT", "InversionCache"]
