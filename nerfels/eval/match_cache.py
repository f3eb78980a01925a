"""An opt-in on-disk cache of feature matches, shared by evaluation runs.

Learned presets (``disk``, ``aliked+lightglue``) spend 10-20 s per pair on the CPU
extracting and matching, and every method that starts from PnP (``pnp``, ``nerfels``,
``colour``, ``planar``, ...) recomputes exactly the same matches.  ``nerfels eval
--match-cache DIR`` (``run_evaluation(..., match_cache=DIR)``) builds the method with
the ``MatchCache`` as its matcher stage (``MethodContext.matcher``), which wraps the
feature pipeline in a ``CachedPipeline``: the first run of a pair writes
``DIR/<key>.npz``, later runs -- of any method -- read it back.

The key is the SHA-256 of everything that decides a pair's matches:

- the cache format version and the preset's name and full frozen config
  (``dataclasses.asdict``: keypoint count, thresholds, ``keypoint_noise_px`` of the
  ``gt`` preset, weights folder, ...);
- per frame: its name, image size, and digests of its colour image, depth map,
  intrinsics and pose (the ``gt`` preset reads depth and poses; content digests also
  catch a sequence reopened with other reader options);
- the state of the random generator handed to ``match_pair`` (the pair's seed).

A cached pair therefore gives the same ``PairMatches`` bit for bit, and the generator
is left in the state the real computation would leave it in (stored beside the
matches), so a cached run's results equal an uncached one's up to timings.  Any
config change misses the cache.  Files are written atomically (temporary file +
``os.replace``), so concurrent workers computing the same pair cannot leave a torn
file; an unreadable file is treated as a miss and rewritten.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from nerfels.atomic import atomic_write
from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.features.base import FeaturePipeline, Keypoints, PairMatches
from nerfels.jsonio import dumps, jsonable

# Bump when the key or the file layout changes: old files then simply miss.
CACHE_VERSION = 1

_ARRAYS = ("ref_xy", "ref_scores", "ref_desc", "query_xy", "query_scores", "query_desc",
           "idx_ref", "idx_query", "scores")


def _digest(a: np.ndarray | None) -> str:
    if a is None:
        return "none"
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _frame_key(frame: Frame) -> dict[str, Any]:
    return {
        "name": frame.name,
        "size": [int(frame.rgb.shape[1]), int(frame.rgb.shape[0])],
        "rgb": _digest(frame.rgb),
        "depth": _digest(frame.depth),
        "K": _digest(np.asarray(frame.K, np.float64)),
        "T_world_cam": _digest(None if frame.T_world_cam is None else np.asarray(frame.T_world_cam, np.float64)),
    }


def _config_dict(pipeline: FeaturePipeline) -> Any:
    """The pipeline's config as JSON-ready data (a dataclass, or None)."""
    config = getattr(pipeline, "config", None)
    if config is None:
        return None
    if not dataclasses.is_dataclass(config):
        raise ConfigError(f"match cache: feature preset {pipeline.name!r} has a config of type "
                          f"{type(config).__name__}, not a dataclass; its matches cannot be keyed")
    return jsonable(dataclasses.asdict(config))


def match_key(pipeline: FeaturePipeline, ref: Frame, query: Frame, rng: np.random.Generator) -> str:
    """The cache key (hex SHA-256) of ``pipeline.match_pair(ref, query, rng)``."""
    payload = {
        "version": CACHE_VERSION,
        "preset": pipeline.name,
        "config": _config_dict(pipeline),
        "ref": _frame_key(ref),
        "query": _frame_key(query),
        "rng": _rng_state(rng),
    }
    text = dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _rng_state(rng: np.random.Generator) -> Any:
    # Big ints (PCG64's 128-bit state) as strings: JSON keeps them exactly either way,
    # but strings also survive tools that read numbers as doubles.
    def conv(v):
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            return str(int(v))
        if isinstance(v, np.ndarray):
            return [conv(x) for x in v.tolist()]
        return v

    return conv(rng.bit_generator.state)


def _restore_rng(rng: np.random.Generator, state: Any) -> None:
    def conv(v):
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, str) and v.lstrip("-").isdigit():
            return int(v)
        return v

    rng.bit_generator.state = conv(state)


class MatchCache:
    """A folder of cached matches (module docstring for the key and guarantees), and the
    matcher stage (``nerfels.methods.stages.MatcherStage``) that reads and writes it.

    Attributes:
        root: the folder (created on first write).
        hits, misses: counts since construction (this process only).
        last_hit: whether the latest ``match_pair`` through it came from the folder
            (None before any, or after the caller reset it).
        pipelines: the ``CachedPipeline``s ``wrap`` made (empty: no PnP stage used it).
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise ConfigError(f"match cache {self.root}: exists and is not a folder")
        self.hits = 0
        self.misses = 0
        self.last_hit: bool | None = None
        self.pipelines: list[CachedPipeline] = []

    def wrap(self, pipeline: FeaturePipeline) -> "CachedPipeline":
        """The matcher stage: ``pipeline``'s matches through this cache."""
        cached = CachedPipeline(pipeline, self)
        self.pipelines.append(cached)
        return cached

    def path(self, key: str) -> Path:
        return self.root / f"{key}.npz"

    def load(self, key: str) -> tuple[PairMatches, Any] | None:
        """``(matches, rng state after matching)`` stored under ``key``, or None."""
        p = self.path(key)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                a = {k: z[k] for k in _ARRAYS}
                meta = json.loads(str(z["meta"]))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # torn or foreign: recompute
            return None
        if meta.get("version") != CACHE_VERSION or meta.get("key") != key:
            return None
        m = PairMatches(
            kp_ref=Keypoints(a["ref_xy"], a["ref_scores"], a["ref_desc"]),
            kp_query=Keypoints(a["query_xy"], a["query_scores"], a["query_desc"]),
            idx_ref=a["idx_ref"], idx_query=a["idx_query"], scores=a["scores"],
        )
        return m, meta["rng_after"]

    def store(self, key: str, matches: PairMatches, rng_after: Any) -> Path:
        """Write ``matches`` under ``key`` atomically; returns the file."""
        self.root.mkdir(parents=True, exist_ok=True)
        meta = dumps({"version": CACHE_VERSION, "key": key, "rng_after": rng_after})
        arrays = {
            "ref_xy": matches.kp_ref.xy, "ref_scores": matches.kp_ref.scores, "ref_desc": matches.kp_ref.descriptors,
            "query_xy": matches.kp_query.xy, "query_scores": matches.kp_query.scores,
            "query_desc": matches.kp_query.descriptors,
            "idx_ref": matches.idx_ref, "idx_query": matches.idx_query, "scores": matches.scores,
        }
        with atomic_write(self.path(key), "wb") as f:
            np.savez(f, meta=np.array(meta), **{k: np.asarray(v) for k, v in arrays.items()})
        return self.path(key)


class CachedPipeline:
    """A ``FeaturePipeline`` that reads a pair's matches from a ``MatchCache`` when
    present and computes (then stores) them otherwise.  ``extract`` is not cached.

    ``last_hit`` says whether the latest ``match_pair`` came from the cache.
    """

    def __init__(self, pipeline: FeaturePipeline, cache: MatchCache):
        self.pipeline = pipeline
        self.cache = cache
        self.name = pipeline.name
        self.last_hit: bool | None = None

    @property
    def config(self):
        return getattr(self.pipeline, "config", None)

    def extract(self, frame: Frame) -> Keypoints:
        return self.pipeline.extract(frame)

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator) -> PairMatches:
        key = match_key(self.pipeline, ref, query, rng)
        found = self.cache.load(key)
        if found is not None:
            matches, rng_after = found
            _restore_rng(rng, rng_after)
            self.cache.hits += 1
            self.last_hit = self.cache.last_hit = True
            return matches
        matches = self.pipeline.match_pair(ref, query, rng)
        self.cache.store(key, matches, _rng_state(rng))
        self.cache.misses += 1
        self.last_hit = self.cache.last_hit = False
        return matches


__all__ = ["CACHE_VERSION", "MatchCache", "CachedPipeline", "match_key"]
