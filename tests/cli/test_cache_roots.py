"""A cache path that is a file, or a cache folder that cannot be written, is one line in
the cache's own words before any pair (``PnPMemo.check_root``,
``InversionCache.check_root``: the harness and `diagnose` ask the caches, not a copy of
their words)."""

from __future__ import annotations

import pytest

from nerfels.cli import main


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from tests.viz.helpers import tiny_sequence

    return tiny_sequence(tmp_path_factory, "cache-roots")


@pytest.mark.parametrize("flag, words", [("--match-cache", "match cache"), ("--inversion-cache", "inversion cache")])
def test_a_cache_that_is_a_file_is_one_line_in_the_caches_words(seq, tmp_path, capsys, flag, words):
    cache = tmp_path / "cache"
    cache.write_text("a file")
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("ref,query,overlap,rot_deg,trans_m\nframe-000000,frame-000001,0.9,1.0,0.05\n")
    runs = {"eval": ["eval", str(seq), "--pairs", str(pairs), "--method", "pnp", "--features", "gt", "--no-progress"],
            "diagnose": ["diagnose", str(seq), "--ref", "0", "--query", "1", "--method", "planar", "--features", "gt"]}
    for command, argv in runs.items():
        out = tmp_path / f"out-{command}"
        assert main([*argv, "--out", str(out), flag, str(cache)]) == 1
        assert capsys.readouterr().err == f"nerfels {command}: error: {words} {cache}: exists and is not a folder\n"
        assert not out.exists()  # refused before anything was written


def test_a_cache_folder_under_a_file_is_one_line_naming_it(tmp_path):
    import errno

    from nerfels.eval.inversion_cache import InversionCache
    from nerfels.methods.memo import PnPMemo

    (tmp_path / "f").write_text("x")
    for check in (PnPMemo.check_root, InversionCache.check_root):
        with pytest.raises(OSError) as info:
            check(tmp_path / "f" / "cache")
        assert (info.value.errno, info.value.filename) == (errno.ENOTDIR, str(tmp_path / "f" / "cache"))
        check(tmp_path / "f" / "cache", writable=False)  # a cache only read: not checked for writing
