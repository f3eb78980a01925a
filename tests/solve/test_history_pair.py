"""A saved history says which pair of which dataset it solved, and is refused on another
(issue 24's probe: a history replayed onto another pair or dataset without complaint)."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError, DatasetError
from nerfels.solve.events import Recorder, StageStart


def _history(tmp_path, pair=True):
    rec = Recorder()
    rec.on_event(StageStart(stage="refine", config={"iters": 3}, T_query_ref=np.eye(4)))
    if pair:
        rec.set_pair(tmp_path / "room", "frame-000010", "frame-000018")
    return rec.save(tmp_path / "h.npz")


def test_the_pair_round_trips_and_is_checked(tmp_path):
    rec = Recorder.load(_history(tmp_path))
    assert rec.pair["dataset"] == "room" and rec.pair["ref"] == "frame-000010" and rec.pair["query"] == "frame-000018"
    rec.check_pair(tmp_path / "room", "frame-000010", "frame-000018")
    rec.check_pair(tmp_path / "moved" / "room", "frame-000010", "frame-000018")  # a moved copy replays
    for dataset, ref, query in [("room", "frame-000010", "frame-000019"), ("room", "frame-000011", "frame-000018"),
                                ("other", "frame-000010", "frame-000018")]:
        with pytest.raises(ConfigError, match=r"h.npz: solved on room frame-000010 -> frame-000018, not ") as info:
            rec.check_pair(tmp_path / dataset, ref, query, tmp_path / "h.npz")
        assert "\n" not in str(info.value)


def test_an_old_history_without_a_pair_still_replays(tmp_path):
    rec = Recorder.load(_history(tmp_path, pair=False))
    assert rec.pair is None
    rec.check_pair(tmp_path / "anything", "a", "b")


def test_a_malformed_pair_is_refused_naming_the_file(tmp_path):
    import json

    path = _history(tmp_path)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["__meta__"]))
    header["pair"] = {"dataset": 3}
    arrays["__meta__"] = np.array(json.dumps(header))
    np.savez(path, **arrays)
    with pytest.raises(DatasetError, match="h.npz: 'pair' must hold"):
        Recorder.load(path)


def test_record_refuses_a_history_of_another_pair(tmp_path, capsys):
    pytest.importorskip("rerun")
    from nerfels.cli import main
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    write_synthetic_sequence(tmp_path / "room", SynthConfig(frames=12, width=80, height=60), progress=False)
    _history(tmp_path)
    out = tmp_path / "r.rrd"
    rc = main(["record", str(tmp_path / "room"), "--ref", "frame-000001", "--query", "frame-000002",
               "--history", str(tmp_path / "h.npz"), "--out", str(out)])
    assert rc == 1 and not out.exists()
    assert "solved on room frame-000010 -> frame-000018, not room frame-000001 -> frame-000002" in capsys.readouterr().err


@pytest.mark.parametrize("break_it", [
    lambda h: h.update(events=3), lambda h: h.update(events=[3]), lambda h: h["events"][0].pop("kind"),
    lambda h: h["events"][0].update(fields={"bogus": 1}), lambda h: h["events"][0].update(arrays=["nope"]),
    lambda h: [1],
], ids=["events-not-a-list", "event-not-an-object", "no-kind", "unknown-field", "missing-array", "header-a-list"])
def test_a_malformed_history_is_one_line_naming_the_file(tmp_path, break_it):
    import json

    path = _history(tmp_path)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["__meta__"]))
    replaced = break_it(header)  # mutates the header; the last case replaces it
    header = replaced if isinstance(replaced, list) else header
    arrays["__meta__"] = np.array(json.dumps(header))
    np.savez(path, **arrays)
    with pytest.raises(DatasetError, match=r"h\.npz: ") as info:
        Recorder.load(path)
    assert "\n" not in str(info.value)


def test_record_with_a_dataset_alone_refuses_a_history_of_another_dataset(tmp_path, capsys):
    """Issue 24's probe, tried again: `record OTHER --history h.npz` (no --ref/--query)
    replayed a history of another dataset without a word."""
    pytest.importorskip("rerun")
    from nerfels.cli import main
    from nerfels.solve.events import Recorder

    rec = Recorder()
    rec.set_pair(tmp_path / "seq", "frame-000000", "frame-000010")
    hist = rec.save(tmp_path / "h.npz")
    other = tmp_path / "seq2"
    other.mkdir()
    assert main(["record", str(other), "--history", str(hist), "--out", str(tmp_path / "r.rrd")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "solved on seq frame-000000 -> frame-000010, not seq2" in err[0]
    assert not (tmp_path / "r.rrd").exists()
