"""A named pose file: one ``T_world_cam`` per frame, overriding a sequence's own poses.

The format is text, one frame a line (``#`` starts a comment line)::

    # T_world_cam, row-major 4 x 4
    frame-000000  r00 r01 r02 tx  r10 r11 r12 ty  r20 r21 r22 tz  0 0 0 1

A frame is named, never numbered, so a file cannot shift by a line against the
sequence it corrects.  ``nerfels mine --poses FILE`` mines with these poses in place of
the sequence's (``--replace-crops MINED`` keeps MINED's Nerfels and re-cuts its crops
at them); :func:`with_poses` is the override itself.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from nerfels.data.frame import Sequence
from nerfels.data.io import check_pose
from nerfels.errors import DatasetError

HEADER = "# T_world_cam, row-major 4 x 4: NAME followed by 16 numbers"


def read_pose_file(path: str | Path) -> dict[str, np.ndarray]:
    """``{frame name: T_world_cam [4, 4] float64}`` from a pose file (module docstring).

    DatasetError naming the file, the line and the frame when a line does not hold a
    name and 16 finite numbers, a pose is not rigid, or a frame is named twice.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "pose file is missing")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(path, f"cannot be read as text ({exc})") from None
    poses: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        name, values = tokens[0], tokens[1:]
        where = f"line {lineno} (frame {name}): "
        if len(values) != 16:
            raise DatasetError(path, f"{where}expected a name and 16 numbers (a row-major 4x4), found {len(values)} numbers")
        try:
            T = np.array([float(v) for v in values], np.float64).reshape(4, 4)
        except ValueError:
            raise DatasetError(path, f"{where}a value is not a number") from None
        if not np.isfinite(T).all():
            raise DatasetError(path, f"{where}pose is not finite")
        if name in poses:
            raise DatasetError(path, f"{where}frame is named twice")
        poses[name] = check_pose(T, path, where=where)
    if not poses:
        raise DatasetError(path, "pose file holds no pose")
    return poses


def write_pose_file(path: str | Path, names: Iterable[str], poses: np.ndarray,  # [F, 4, 4] T_world_cam
                    comment: str = "") -> Path:
    """Write ``names`` and their ``poses`` as a pose file (every digit of a float64 kept,
    so :func:`read_pose_file` returns the same numbers); returns the path."""
    names, poses = [str(n) for n in names], np.asarray(poses, np.float64)
    if poses.shape != (len(names), 4, 4):
        raise ValueError(f"write_pose_file: {len(names)} names and poses of shape {poses.shape}")
    lines = [HEADER] + [f"# {c}" for c in comment.splitlines() if c]
    lines += [n + " " + " ".join(repr(float(x)) for x in T.ravel()) for n, T in zip(names, poses)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def with_poses(sequence: Sequence, poses: Mapping[str, np.ndarray], source: str | Path,
               frames: Iterable[int] | None = None) -> Sequence:
    """``sequence`` with ``poses`` in place of its own (``Sequence.poses`` and every
    frame's ``T_world_cam``); frames the mapping does not name keep theirs.

    ``frames``: the frame indices that must have a pose (default: none, a partial
    override; ``nerfels mine --poses`` asks for every frame it uses).  DatasetError
    naming ``source`` and the frame when one of them has none, or when the mapping
    names a frame the sequence does not have.
    """
    unknown = [n for n in poses if n not in sequence.names]
    if unknown:
        raise DatasetError(source, f"frame {unknown[0]} is not a frame of {sequence.root} "
                           f"({len(unknown)} such; names look like {', '.join(sequence.names[:2])})")
    needed = () if frames is None else frames
    missing = [sequence.names[int(i)] for i in needed if sequence.names[int(i)] not in poses]
    if missing:
        raise DatasetError(source, f"no pose for frame {missing[0]} ({len(missing)} of the frames used have none)")
    new = np.asarray(sequence.poses, np.float64).copy()
    for name, T in poses.items():
        new[sequence.index(name)] = T
    load = sequence.load_frame

    def load_frame(i: int):
        return dataclasses.replace(load(i), T_world_cam=new[i].copy())

    return dataclasses.replace(sequence, poses=new, load_frame=load_frame)


def poses_digest(poses: Mapping[str, np.ndarray]) -> str:
    """SHA-256 of the names and values of ``poses`` (a mining cache's key)."""
    h = hashlib.sha256()
    for name in sorted(poses):
        h.update(name.encode())
        h.update(np.ascontiguousarray(poses[name], np.float64).tobytes())
    return h.hexdigest()
