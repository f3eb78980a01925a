"""``nerfels.errors``' shared checks: ``keep_existing`` (STYLE principle 20: an existing
output is kept unless the user said ``--overwrite``) and ``did_you_mean`` (a mistyped name's
near miss, the one wording of every "unknown option / value / method / preset" line)."""

from __future__ import annotations

import pytest

from nerfels.errors import ConfigError, OutputExistsError, did_you_mean, keep_existing, near_misses


def test_an_existing_file_is_kept_and_named_with_the_flag(tmp_path):
    f = tmp_path / "p.csv"
    keep_existing("--out", f, overwrite=False)  # nothing there: nothing to keep
    f.write_text("old")
    with pytest.raises(OutputExistsError) as exc:
        keep_existing("--out", f, overwrite=False)
    text = str(exc.value)
    assert text == f"--out {f} exists; pass --overwrite to replace it, or choose another --out"
    assert "\n" not in text and isinstance(exc.value, ConfigError)  # one line, exit 1 through main
    keep_existing("--out", f, overwrite=True)
    assert f.read_text() == "old"  # the check itself never touches the file


def test_a_folder_counts_only_when_not_empty_or_for_the_files_written_into_it(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    keep_existing("OUT", d, overwrite=False)  # the user's mkdir: nothing to lose
    keep_existing("--out", d, overwrite=False, inside=("diagnosis.json", "diagnosis.png"))
    (d / "notes.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match=r"^OUT .*/out exists and is not empty; pass --overwrite"):
        keep_existing("OUT", d, overwrite=False)
    # a folder output with its own files: another file in it is not one of them
    keep_existing("--out", d, overwrite=False, inside=("diagnosis.json", "diagnosis.png"))
    (d / "diagnosis.png").write_bytes(b"png")
    with pytest.raises(OutputExistsError, match=r"diagnosis.png exists; pass --overwrite to replace it"):
        keep_existing("--out", d, overwrite=False, inside=("diagnosis.json", "diagnosis.png"))
    (d / "diagnosis.json").write_text("{}")
    with pytest.raises(OutputExistsError, match=r"diagnosis.json, diagnosis.png exist; pass --overwrite to replace "
                                                r"them, or choose another --out"):
        keep_existing("--out", d, overwrite=False, inside=("diagnosis.json", "diagnosis.png"))


def test_a_broken_link_is_an_existing_output_too(tmp_path):
    link = tmp_path / "r.rrd"
    link.symlink_to(tmp_path / "gone.rrd")
    with pytest.raises(OutputExistsError):
        keep_existing("--record", link, overwrite=False)


@pytest.mark.parametrize("typed, names, wanted", [
    ("n_selct", ["n_select", "iters", "solver", "lambda_photo"], ["n_select"]),   # a letter dropped
    ("lmm", ["adam", "lm"], ["lm"]),                                               # a letter doubled
    ("patchh", ["none", "patch", "frame", "frame-rgb"], ["patch"]),
    ("studentt", ["none", "huber", "cauchy", "student-t"], ["student-t"]),         # a hyphen left out
    ("Planar", ["planar", "pnp", "colour"], ["planar"]),                           # the case alone
    ("nois", ["paper-real", "paper", "paper-synthetic", "noise", "fast"], ["noise"]),
    ("xyz", ["adam", "lm"], []),                                                   # nothing near: no guess
])
def test_near_misses_of_real_misspellings(typed, names, wanted):
    got = near_misses(typed, names)
    assert (got[:1] == wanted) if wanted else (got == [])


def test_did_you_mean_words_one_two_or_three_names():
    assert did_you_mean("n_selct", ["n_select"]) == " (did you mean 'n_select'?)"
    two = did_you_mean("lr", ["lr1", "lr2"])  # equally near: difflib's order
    assert two in (" (did you mean 'lr1' or 'lr2'?)", " (did you mean 'lr2' or 'lr1'?)")
    three = did_you_mean("ab", ["abc", "abd", "abe", "abf"])  # at most three, the last after "or"
    assert three.startswith(" (did you mean '") and three.count("'") == 6 and ", " in three and " or " in three
    assert did_you_mean("qqqq", ["adam", "lm"]) == ""


def test_the_same_name_in_another_case_comes_before_difflibs_nearer_one():
    # difflib alone ranks 'Adams' first (0.89 against 0.75 for 'adam', case counted); the
    # user meant the name that differs in case only, so it is named first
    import difflib

    assert difflib.get_close_matches("Adam", ["adam", "Adams"], cutoff=0.6) == ["Adams", "adam"]
    assert near_misses("Adam", ["adam", "Adams"]) == ["adam", "Adams"]
    assert did_you_mean("Adam", ["adam", "Adams"]) == " (did you mean 'adam' or 'Adams'?)"


def test_a_misspelt_name_in_capitals_is_found_by_its_lowercase():
    # case-sensitive, 'N_SELCT' shares only '_' with 'n_select' (ratio 0.13): nothing near;
    # lowercased it is one letter short (0.93)
    import difflib

    assert difflib.get_close_matches("N_SELCT", ["n_select", "iters", "solver"], cutoff=0.6) == []
    assert near_misses("N_SELCT", ["n_select", "iters", "solver"]) == ["n_select"]
