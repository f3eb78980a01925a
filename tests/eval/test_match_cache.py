"""The opt-in matches cache of the evaluation harness (``eval --match-cache``: a
``nerfels.methods.memo.PnPMemo`` kept on disk).

Real runs of the ``pnp`` and ``colour`` methods with ``gt`` matches (keypoint noise
drawn from the pair's seed) on a small synthetic sequence: a cached run must give the
same records as an uncached one (up to timings), read every pair from the cache the
second time, and any change of what decides the matches must miss it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nerfels.cli import main as cli_main
from nerfels.data.pairs import PairRecord, write_pairs_csv
from nerfels.errors import ConfigError
from nerfels.eval.harness import run_evaluation
from nerfels.methods.memo import PnPMemo, match_key
from nerfels.methods import MethodContext, PoseResult, register

N_FRAMES = 4


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> tuple[Path, Path, list[tuple[str, str]]]:
    """(sequence folder, pairs CSV, keys): 4 synthetic 160x120 frames, 3 pairs."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("cache")
    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=N_FRAMES, width=160, height=120), progress=False)
    names = [f"frame-{i:06d}" for i in range(N_FRAMES)]
    keys = [(names[0], names[1]), (names[1], names[2]), (names[0], names[2])]
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord(r, q, 0.6, 5.0, 0.1) for r, q in keys])
    return seq, pairs, keys


def _strip(results: dict) -> list[dict]:
    """Records without what a cache may change: timings (``seconds`` at any depth: the
    refining methods time their solver too) and the hit/miss flag."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if k not in ("seconds", "match_cache")}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    return [clean(rec) for rec in results["pairs"]]


def _files(d: Path) -> set[str]:
    return {p.name for p in d.glob("*.npz")}


def test_cached_run_is_identical_and_hits(scene, tmp_path):
    seq, pairs, keys = scene
    ctx = MethodContext(features="gt", keypoint_noise_px=1.5, seed=3)
    cache = tmp_path / "cache"
    plain = run_evaluation(seq, pairs, "pnp", ctx, tmp_path / "plain", progress=False)
    assert all(r["status"] == "ok" for r in plain["pairs"])  # a real PnP on real matches
    assert all("match_cache" not in r for r in plain["pairs"])

    first = run_evaluation(seq, pairs, "pnp", ctx, tmp_path / "first", progress=False, match_cache=cache)
    assert [r["match_cache"] for r in first["pairs"]] == ["miss"] * len(keys)
    assert len(_files(cache)) == len(keys)
    assert not list(cache.glob("*.tmp"))  # atomic writes leave no temporaries
    # Spawned workers read the same files: every pair a hit, records unchanged.
    second = run_evaluation(seq, pairs, "pnp", ctx, tmp_path / "second", progress=False, match_cache=cache,
                            workers=2)
    assert [r["match_cache"] for r in second["pairs"]] == ["hit"] * len(keys)
    assert _strip(plain) == _strip(first) == _strip(second)
    assert plain["summary"] == second["summary"]
    assert plain["config"] == second["config"]  # the cache is not part of the run's identity

    # Another method on the same matches reads them too, and gives what it gives uncached.
    colour_ctx = MethodContext(features="gt", keypoint_noise_px=1.5, seed=3, options={"iters": 5})
    c_plain = run_evaluation(seq, pairs, "colour", colour_ctx, tmp_path / "c-plain", progress=False)
    c_cached = run_evaluation(seq, pairs, "colour", colour_ctx, tmp_path / "c-cached", progress=False,
                              match_cache=cache)
    assert [r["match_cache"] for r in c_cached["pairs"]] == ["hit"] * len(keys)
    assert _strip(c_plain) == _strip(c_cached)
    assert len(_files(cache)) == len(keys)


@pytest.mark.parametrize("change", [
    {"keypoint_noise_px": 2.0},  # the gt preset's config
    {"seed": 4},  # the pair's seed, hence the generator state
    {"options": {"features_depth_rel_tol": 0.1}},  # a preset option through the method
])
def test_a_config_change_misses_the_cache(scene, tmp_path, change):
    seq, pairs, keys = scene
    base = dict(features="gt", keypoint_noise_px=1.5, seed=3, options={})
    cache = tmp_path / "cache"
    run_evaluation(seq, pairs, "pnp", MethodContext(**base), tmp_path / "a", progress=False, match_cache=cache)
    before = _files(cache)
    other = run_evaluation(seq, pairs, "pnp", MethodContext(**{**base, **change}), tmp_path / "b",
                           progress=False, match_cache=cache)
    assert [r["match_cache"] for r in other["pairs"]] == ["miss"] * len(keys)
    after = _files(cache)
    assert len(after) == 2 * len(keys) and before < after


def test_key_depends_on_frame_content_and_rng_is_restored(scene):
    from nerfels.data import open_sequence
    from nerfels.features import get_features

    seq = open_sequence(scene[0])
    ref, query = seq[0], seq[1]
    pipe = get_features("gt", keypoint_noise_px=2.0)
    k0 = match_key(pipe, ref, query, np.random.default_rng(5))
    assert k0 == match_key(pipe, ref, query, np.random.default_rng(5))
    assert k0 != match_key(pipe, ref, query, np.random.default_rng(6))
    assert k0 != match_key(pipe, query, ref, np.random.default_rng(5))  # ordered pair
    brighter = type(query)(**{**query.__dict__, "rgb": np.clip(query.rgb.astype(int) + 1, 0, 255).astype(np.uint8)})
    assert k0 != match_key(pipe, ref, brighter, np.random.default_rng(5))

    # After a hit the generator is where the real computation leaves it.
    rng_real = np.random.default_rng(5)
    real = pipe.match_pair(ref, query, rng_real)
    assert len(real) > 20
    cache = PnPMemo(size=0, root=Path(scene[0]).parent / "unit-cache")  # disk only
    cached = cache.wrap(pipe)
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    m_miss = cached.match_pair(ref, query, rng_a)
    m_hit = cached.match_pair(ref, query, rng_b)
    assert (cache.match_misses, cache.match_hits, cache.disk_hits) == (1, 1, 1) and cache.last_hit is True
    for m in (m_miss, m_hit):
        np.testing.assert_array_equal(m.xy_ref, real.xy_ref)
        np.testing.assert_array_equal(m.xy_query, real.xy_query)
        np.testing.assert_array_equal(m.kp_ref.scores, real.kp_ref.scores)
        np.testing.assert_array_equal(m.scores, real.scores)
        assert m.kp_ref.descriptors.shape == real.kp_ref.descriptors.shape
    assert m_hit.xy_query.dtype == real.xy_query.dtype
    draws = [r.random(3) for r in (rng_real, rng_a, rng_b)]
    np.testing.assert_array_equal(draws[0], draws[1])
    np.testing.assert_array_equal(draws[0], draws[2])

    # A torn file is a miss and is rewritten, not an error.
    path = cache.path(k0)
    path.write_bytes(path.read_bytes()[:100])
    again = cached.match_pair(ref, query, np.random.default_rng(5))
    assert cache.last_hit is False
    np.testing.assert_array_equal(again.xy_query, real.xy_query)
    assert cache.load(k0) is not None


class _NoPnP:
    name = "no-pnp"

    def estimate(self, ref, query, observers=()):
        return PoseResult.failed("never runs")


@register("no-pnp-stage")
def _make_no_pnp(context: MethodContext) -> _NoPnP:
    return _NoPnP()


def test_errors_and_cli(scene, tmp_path, capsys):
    seq, pairs, keys = scene
    with pytest.raises(ConfigError, match="no PnP feature-matching stage"):
        run_evaluation(seq, pairs, "no-pnp-stage", MethodContext(), tmp_path / "x", progress=False,
                       match_cache=tmp_path / "c")
    not_dir = tmp_path / "file"
    not_dir.write_text("")
    with pytest.raises(ConfigError, match="not a folder"):
        run_evaluation(seq, pairs, "pnp", MethodContext(features="gt"), tmp_path / "y", progress=False,
                       match_cache=not_dir)

    cache = tmp_path / "cli-cache"
    argv = ["eval", str(seq), "--pairs", str(pairs), "--features", "gt", "--keypoint-noise", "1",
            "--no-progress", "--match-cache", str(cache)]
    assert cli_main([*argv, "--out", str(tmp_path / "cli1")]) == 0
    assert cli_main([*argv, "--out", str(tmp_path / "cli2")]) == 0
    import json

    r1, r2 = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("cli1", "cli2"))
    assert [r["match_cache"] for r in r2["pairs"]] == ["hit"] * len(keys)
    assert _strip(r1) == _strip(r2)
    assert len(_files(cache)) == len(keys)


def test_a_perturbed_pnp_stage_is_cached_too(scene, tmp_path):
    """``init_perturb_m`` wraps the PnP stage (``PerturbedPnP``): a method built with the
    disk memo (``MethodContext.pnp_memo``) matches through it inside the wrapper, so a
    second solve of the pair reads it and ends at the same pose."""
    from nerfels.data import open_sequence
    from nerfels.methods import get_method
    from nerfels.methods.pnp import PnPMethod

    seq = open_sequence(scene[0])
    cache = PnPMemo(size=0, root=tmp_path / "c")
    ctx = MethodContext(features="gt", keypoint_noise_px=1.0, options={"init_perturb_m": 0.1, "iters": 2},
                        pnp_memo=cache)
    m = get_method("planar", ctx)
    assert not isinstance(m.pnp, PnPMethod)
    assert cache.n_wrapped == 1 and m.pnp.pnp.stage.pipeline is cache.pipeline
    first = m.estimate(seq[0], seq[1])
    assert (cache.match_misses, cache.match_hits, cache.last_hit) == (1, 0, False) and first.status == "ok"
    second = m.estimate(seq[0], seq[1])
    assert (cache.match_misses, cache.match_hits, cache.last_hit) == (1, 1, True)
    np.testing.assert_array_equal(second.T_query_ref, first.T_query_ref)
    np.testing.assert_array_equal(second.T_query_ref_init, first.T_query_ref_init)
    assert first.extras["init_perturbation"]["translation_m"] == 0.1
