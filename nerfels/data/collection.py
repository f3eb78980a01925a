"""Scene collections: a folder of RGB-D sequences used as one dataset.

The paper evaluates on ScanNet's test scenes, about a hundred sequences, each with its
own decoder.  A *collection* is a folder that is not itself a sequence but holds
sequences in its subfolders, one or two levels down: a ScanNet ``scans_test/`` export
(``scene0707_00/``, ...), a folder of 7-Scenes scenes (``redkitchen/seq-01/``, ...), or
several ``nerfels synth`` outputs.  Each sequence is a :class:`Scene` named by its path
relative to the collection root (``redkitchen/seq-01``), the name the pairs file's
``scene`` column, ``results.json`` records and ``train-many``'s output folders use.

    from nerfels.data.collection import open_dataset
    data = open_dataset("scans_test/")        # a Sequence, or a Collection of scenes
    for scene in data.scenes:
        seq = scene.open()                    # a lazy Sequence, as open_sequence gives

A folder that is a sequence is never a collection, so single sequences behave exactly
as before.  Subfolders whose names start with ``.`` or ``_`` are not looked into.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nerfels.data.frame import Sequence
from nerfels.data.pairs import PairSearch, search_pairs
from nerfels.data.readers import FORMATS, detect_format, open_sequence
from nerfels.errors import ConfigError, DatasetError, did_you_mean

# How far below the collection root sequences are looked for: ScanNet's scans_test/
# holds scenes directly, a folder of 7-Scenes scenes holds them one level deeper.
MAX_DEPTH = 2


@dataclass(frozen=True)
class Scene:
    """One sequence of a collection.

    Attributes:
        name: the folder's path relative to the collection root, ``/``-separated.
        path: the sequence folder.
        format: its format (a key of :data:`nerfels.data.readers.FORMATS`).
    """

    name: str
    path: Path
    format: str

    def open(self, **kwargs) -> Sequence:
        """The scene as a lazy :class:`Sequence` (``kwargs`` go to ``open_sequence``)."""
        return open_sequence(self.path, format=self.format, **kwargs)


@dataclass(frozen=True)
class Collection:
    """A folder of sequences (see the module docstring).

    Attributes:
        root: the collection folder.
        scenes: its sequences, sorted by name (at least one).
    """

    root: Path
    scenes: tuple[Scene, ...]

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.scenes]

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, name: str) -> Scene:
        for scene in self.scenes:
            if scene.name == name:
                return scene
        sample = ", ".join(self.names[:3])
        raise DatasetError(self.root, f"no scene named {name!r} in this collection (its scenes: {sample}, ...)")


def _sequence_format(path: Path, format: str | None) -> str | None:
    """The format of ``path`` when it is a sequence folder (``format`` when given and its
    layout matches), else None; DatasetError when it matches several formats."""
    if format is not None:
        if format not in FORMATS:
            raise ConfigError(f"unknown dataset format {format!r}{did_you_mean(format, FORMATS)}; "
                              f"expected one of {', '.join(FORMATS)}")
        return format if FORMATS[format].detect(path) else None
    found = [name for name, reader in FORMATS.items() if reader.detect(path)]
    if len(found) > 1:
        raise DatasetError(path, f"matches several formats ({', '.join(found)}); choose one with --format")
    return found[0] if found else None


def _find_scenes(root: Path, folder: Path, format: str | None, depth: int, out: list[Scene]) -> None:
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith((".", "_"))):
        fmt = _sequence_format(sub, format)
        if fmt is not None:
            out.append(Scene(sub.relative_to(root).as_posix(), sub, fmt))
        elif depth < MAX_DEPTH:
            _find_scenes(root, sub, format, depth + 1, out)


def find_collection(path: str | Path, format: str | None = None) -> Collection | None:
    """The collection in ``path``, or None when ``path`` is itself a sequence.

    DatasetError naming the folder when it is missing, or neither a sequence nor a
    folder with a sequence up to :data:`MAX_DEPTH` levels down (the message lists what
    each format expects).
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "is a file, expected a dataset folder" if root.exists() else "dataset folder is missing")
    if _sequence_format(root, format) is not None:
        return None
    scenes: list[Scene] = []
    _find_scenes(root, root, format, 1, scenes)
    if not scenes:
        if format is not None:
            raise DatasetError(root, f"is not a {format} sequence, nor a folder of {format} sequences "
                                     f"(up to {MAX_DEPTH} levels down)")
        try:
            detect_format(root)  # raises the message that lists every format's layout
        except DatasetError as exc:
            raise DatasetError(root, f"{exc.problem}; nor does any subfolder up to {MAX_DEPTH} levels down, "
                                     "so it is not a collection of sequences either") from None
    return Collection(root, tuple(scenes))


def open_dataset(path: str | Path, format: str | None = None, **kwargs) -> Sequence | Collection:
    """``path`` as a :class:`Sequence` (``open_sequence(path, format, **kwargs)``) when it is
    one, else as a :class:`Collection` of the sequences below it."""
    collection = find_collection(path, format)
    return open_sequence(path, format=format, **kwargs) if collection is None else collection


def scene_seed(base_seed: int, scene: str) -> int:
    """Seed in ``[0, 2**32)`` of one scene's random draws (its ``--max-pairs`` sample),
    so that each scene's draw depends on its name only, not on the other scenes."""
    return zlib.crc32(f"{int(base_seed)}:{scene}".encode("utf-8"))


def search_collection_pairs(collection: Collection, seed: int = 0, **options: Any) -> dict[str, PairSearch]:
    """:func:`nerfels.data.pairs.search_pairs` on every scene, by scene name, with its
    keyword ``options`` (``stride``, ``max_pairs``, ...).

    ``max_pairs`` is per scene, each scene's draw seeded with ``scene_seed(seed, name)``,
    so a scene's pairs are those ``nerfels pairs`` picks on that scene alone with that
    seed.  The pairs carry their scene's name (``PairRecord.scene``).
    """
    out = {}
    for scene in collection.scenes:
        found = search_pairs(scene.open(), seed=scene_seed(seed, scene.name), **options)
        out[scene.name] = dataclasses.replace(
            found, pairs=tuple(dataclasses.replace(p, scene=scene.name) for p in found.pairs))
    return out


__all__ = ["MAX_DEPTH", "Collection", "Scene", "find_collection", "open_dataset", "scene_seed",
           "search_collection_pairs"]
