"""A run's config with a key this code does not know (written by a newer nerfels).

Decided: refuse, naming the key, its value and the version that wrote the file, unless
the file lists the key among those that never change a result (``config_informational``,
beside the config: code before session 19 ignores that top-level key, so today's files
still resume there); such a key is ignored.  Before, the key read as "holds results of a
different run (future_option: stored 3, now None)" with only ``--overwrite`` offered, and
a newer nerfels had no way to add a key for information only (session 18's
``model_sha256`` made every file it wrote unresumable by the code before it).
"""

from __future__ import annotations

import json

import pytest

from nerfels import __version__
from nerfels.errors import ConfigError
from nerfels.eval.harness import run_evaluation
from nerfels.methods import MethodContext

from .test_harness import scene  # noqa: F401  (the fixture: 6 small synthetic frames, 10 pairs)


@pytest.fixture
def three_done(scene, tmp_path):  # noqa: F811
    """(scene, context, calls log, results.json, its document) of a run stopped after 3 pairs."""
    seq, pairs, keys = scene
    log = tmp_path / "calls.txt"
    ctx = MethodContext(features="gt", options={"log": str(log)})
    out = tmp_path / "run"
    run_evaluation(seq, pairs, "perturbed-gt", ctx, out, max_pairs=3, progress=False)
    results = out / "results.json"
    return scene, ctx, log, results, json.loads(results.read_text())


def _calls(log) -> int:
    return len(log.read_text().splitlines())


def test_a_run_lists_the_config_keys_that_never_change_a_result(three_done):
    from nerfels.eval.harness import INFORMATIONAL_CONFIG_KEYS

    *_, doc = three_done
    assert doc["config_informational"] == list(INFORMATIONAL_CONFIG_KEYS) == ["nerfels_version"]
    assert set(doc["config_informational"]) <= set(doc["config"])


def test_an_unknown_key_refuses_the_resume_naming_it_and_the_version(three_done):
    (seq, pairs, keys), ctx, log, results, doc = three_done
    newer = {**doc, "config": {**doc["config"], "future_option": 3, "nerfels_version": "9.9.0"}}
    results.write_text(json.dumps(newer))
    with pytest.raises(ConfigError) as err:
        run_evaluation(seq, pairs, "perturbed-gt", ctx, results.parent, progress=False)
    text = str(err.value)
    assert f"written by nerfels 9.9.0 (this is {__version__})" in text
    assert "config keys this nerfels does not know ('future_option' = 3)" in text
    assert "--overwrite" in text and "\n" not in text
    assert _calls(log) == 3 and json.loads(results.read_text()) == newer  # nothing ran, the file untouched


def test_an_unknown_key_the_file_declares_informational_is_ignored(three_done):
    (seq, pairs, keys), ctx, log, results, doc = three_done
    newer = {**doc, "config": {**doc["config"], "written_on": "host-a", "nerfels_version": "9.9.0"},
             "config_informational": ["nerfels_version", "written_on"]}
    results.write_text(json.dumps(newer))
    full = run_evaluation(seq, pairs, "perturbed-gt", ctx, results.parent, progress=False)
    assert full["complete"] and full["pairs"][:3] == doc["pairs"]
    assert _calls(log) == len(keys)  # the 3 finished pairs were not solved again
    # a key the file declares informational that this code knows is still compared
    # (a newer file cannot turn off the check of a key that changes this code's result)
    changed = json.loads(results.read_text())
    changed["config"]["seed"] = 99
    changed["config_informational"] = ["nerfels_version", "seed"]
    results.write_text(json.dumps(changed))
    with pytest.raises(ConfigError, match=r"holds results of a different run \(seed: stored 99, now 0\)"):
        run_evaluation(seq, pairs, "perturbed-gt", ctx, results.parent, progress=False)
