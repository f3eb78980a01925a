"""Model files are read without running code from them: a malicious pickle saved as
``model.pt`` / ``scene_nerf.pt`` is refused by every command that loads one (its payload
never runs; one error line naming the file), and ``--resume`` checks its checkpoint
before mining or loading frames."""

from __future__ import annotations

import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from nerfels.cli import main


class Payload:
    """Unpickling this runs ``exec`` of a line that creates ``marker``."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').close()",)


def write_malicious(path: Path, marker: Path, kind: str) -> Path:
    """``kind`` ``"zip"``: a ``torch.save`` file that looks like a model (right format and
    version) with the payload as its codes; ``"raw2"`` / ``"raw4"``: a bare pickle of the
    payload at protocol 2 (torch's legacy format starts so) or 4."""
    if kind == "zip":
        torch.save({"format": "nerfels-model", "version": 1, "codes": Payload(marker)}, path)
    else:
        path.write_bytes(pickle.dumps(Payload(marker), protocol=int(kind[-1])))
    return path


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    """A 6-frame 64 x 48 synthetic room and a pairs CSV of two of its frames (~1 s)."""
    from nerfels.data.pairs import PairRecord, write_pairs_csv
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("safe_seq")
    write_synthetic_sequence(root / "seq", SynthConfig(frames=6, width=64, height=48), progress=False, workers=1)
    write_pairs_csv(root / "pairs.csv", [PairRecord("frame-000000", "frame-000001", 0.7, 2.0, 0.1)])
    return root


@pytest.fixture(autouse=True)
def _restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("kind", ["zip", "raw2", "raw4"])
def test_payload_is_live_under_an_unsafe_load(tmp_path, kind):
    """The test's payload does run when a file is unpickled the old way, so its absence
    below means the load refused it."""
    marker = tmp_path / "ran"
    path = write_malicious(tmp_path / "model.pt", marker, kind)
    try:
        torch.load(path, weights_only=False)
    except RuntimeError:  # a bare pickle runs while torch reads its "magic number", then fails
        assert kind.startswith("raw")
    assert marker.is_file()


def _commands(seq: Path, evil: Path, out: Path) -> dict[str, list[str]]:
    ds, pairs = str(seq / "seq"), str(seq / "pairs.csv")
    pair = ["--ref", "frame-000000", "--query", "frame-000001"]
    return {
        "solve": ["solve", ds, *pair, "--model", str(evil), "--features", "gt", "--threads", "1"],
        "eval-nerfels": ["eval", ds, "--pairs", pairs, "--method", "nerfels", "--model", str(evil), "--features", "gt",
                         "--out", str(out / "eval-nerfels"), "--no-progress"],
        "eval-inerf": ["eval", ds, "--pairs", pairs, "--method", "inerf", "--model", str(evil), "--features", "gt",
                       "--out", str(out / "eval-inerf"), "--no-progress"],
        "train": ["train", ds, "--out", str(evil), "--resume", "--iters", "2", "--quiet"],
        "train-scene": ["train-scene", ds, "--out", str(evil), "--resume", "--iters", "2", "--quiet"],
    }


@pytest.mark.parametrize("kind", ["zip", "raw2"])
@pytest.mark.parametrize("command", ["solve", "eval-nerfels", "eval-inerf", "train", "train-scene"])
def test_every_loading_command_refuses_a_malicious_model(seq, tmp_path, capsys, command, kind):
    marker = tmp_path / "ran"
    evil = write_malicious(tmp_path / ("scene_nerf.pt" if command in ("eval-inerf", "train-scene") else "model.pt"),
                           marker, kind)
    before = evil.read_bytes()
    assert main(_commands(seq, evil, tmp_path)[command]) == 1
    err = capsys.readouterr().err.strip()
    assert not marker.exists(), "the payload ran"
    assert len(err.splitlines()) == 1 and str(evil) in err and "refused" in err, err
    assert "asks for the Python global exec)" in err  # names what the file asked for
    assert evil.read_bytes() == before  # --resume did not write over it
    # nothing was mined or evaluated before the refusal
    assert not list(tmp_path.glob("*.mined.*")) and not list(tmp_path.glob("eval-*/results.json"))


def test_view_refuses_before_serving(seq, tmp_path):
    """The real console script: exit 1 with one line on stderr, no URL printed (a served
    app would block until the timeout)."""
    marker = tmp_path / "ran"
    # a bare pickle of protocol 4: torch would also warn about the protocol, on a second line
    evil = write_malicious(tmp_path / "model.pt", marker, "raw4")
    exe = Path(sys.executable).with_name("nerfels")
    proc = subprocess.run([str(exe), "view", str(seq / "seq"), "--model", str(evil), "--port", "0"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert not marker.exists(), "the payload ran"
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nerfels view: error: ") and str(evil) in lines[0], proc.stderr
    assert "serving" not in proc.stdout


@pytest.mark.parametrize("command,wrong", [("train", "nerfels-scene-nerf"), ("train-scene", "nerfels-model")])
def test_resume_with_a_wrong_file_fails_before_mining_or_loading_frames(tmp_path, capsys, command, wrong):
    """The dataset does not exist: a run that mined or opened frames first would fail on
    the dataset; it fails on the checkpoint, naming it and what it holds."""
    out = tmp_path / "x.pt"
    torch.save({"format": wrong, "version": 1}, out)
    assert main([command, str(tmp_path / "no-such-dataset"), "--out", str(out), "--resume", "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out) in err and f"found {wrong!r}" in err, err
    assert "no-such-dataset" not in err
    assert not list(tmp_path.glob("*.mined.*"))


def test_resume_without_trainer_state_fails_before_mining(tmp_path, capsys):
    """A model.pt saved without the optimiser state (e.g. stripped for sharing) cannot be
    resumed: said before mining, naming the file."""
    from nerfels.render import DecoderConfig
    from nerfels.train import AutoDecoder, TrainConfig, save_checkpoint

    trainer = AutoDecoder(TrainConfig(decoder=DecoderConfig(width=16, depth=2, skips=(), view_width=8, code_dim=4)), 3)
    T_world_nerfel = torch.eye(4, dtype=torch.float64).expand(3, 4, 4).numpy()  # [3, 4, 4]
    out = save_checkpoint(tmp_path / "model.pt", trainer, T_world_nerfel, 0.3)
    blob = torch.load(out, weights_only=True)
    blob["trainer"] = None
    torch.save(blob, out)
    assert main(["train", str(tmp_path / "no-such-dataset"), "--out", str(out), "--resume", "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"nerfels train: error: {out}: holds no trainer state to resume from"


# ---------------------------------------------------------------- the other readers


def _pickled_object_array(marker: Path):
    """An object array whose element unpickles by running the payload."""
    import numpy as np

    a = np.empty(1, dtype=object)
    a[0] = Payload(marker)
    return a


def test_npz_and_npy_readers_refuse_pickled_objects(tmp_path):
    """Histories, mined sets, match caches and t-SNE files read with allow_pickle=False: an
    object array in them is an error naming the file (a cache miss for the match cache),
    and its payload never runs."""
    import numpy as np

    from nerfels.errors import DatasetError
    from nerfels.methods.memo import _ARRAYS, PnPMemo
    from nerfels.mining import MinedSet
    from nerfels.mining.mine import _CROP_ARRAYS, _NERFEL_ARRAYS
    from nerfels.solve.events import Recorder
    from nerfels.train.tsne import read_tsne

    marker = tmp_path / "ran"
    evil = _pickled_object_array(marker)
    live = tmp_path / "live.npy"
    np.save(live, evil)
    np.load(live, allow_pickle=True)
    assert marker.is_file()  # the payload is live under a pickle-allowing load
    marker.unlink()

    history = tmp_path / "run.npz"
    np.savez(history, __meta__=evil)
    with pytest.raises(DatasetError, match="not a nerfels event recording") as info:
        Recorder.load(history)
    assert str(info.value).startswith(str(history))

    mined = tmp_path / "mined.npz"
    np.savez(mined, **{k: evil for k in _CROP_ARRAYS + _NERFEL_ARRAYS + ("radius", "frame_names")})
    with pytest.raises(DatasetError, match="could not be read as .npz") as info:
        MinedSet.load(mined)
    assert str(info.value).startswith(str(mined))

    cache = PnPMemo(root=tmp_path / "cache")
    cache.root.mkdir()
    np.savez(cache.path("k"), **{k: evil for k in _ARRAYS}, meta=evil)
    assert cache.load("k") is None  # recomputed, not unpickled

    model = tmp_path / "model.pt"
    np.save(model.with_suffix(".tsne.npy"), evil)
    with pytest.raises(DatasetError, match="not a t-SNE .npy") as info:
        read_tsne(model, 1)
    assert str(info.value).startswith(str(model.with_suffix(".tsne.npy")))
    assert not marker.exists(), "a payload ran"


def _broken_files(tmp_path: Path, good: Path) -> dict[str, Path]:
    """``good`` empty, cut short, with bytes flipped inside its compressed members, and a folder."""
    data = good.read_bytes()
    flipped = bytearray(data)
    for i in range(len(data) // 4, len(data) - len(data) // 4, 97):
        flipped[i] ^= 0x55
    out = {"empty": b"", "truncated": data[: len(data) // 2], "corrupt": bytes(flipped)}
    files = {}
    for name, content in out.items():
        files[name] = tmp_path / f"{name}{good.suffix}"
        files[name].write_bytes(content)
    files["folder"] = tmp_path / f"folder{good.suffix}"
    files["folder"].mkdir()
    return files


@pytest.mark.parametrize("case", ["empty", "truncated", "corrupt", "folder"])
def test_a_broken_history_mined_set_or_tsne_is_one_line_naming_the_file(tmp_path, capsys, case):
    """An empty ``.npz`` raised numpy's EOFError, a truncated one zipfile's BadZipFile, from
    ``Recorder.load`` (``record --history``, ``view --history``: a traceback), ``MinedSet.load``
    (``train --mined``) and ``read_tsne`` alike (session 17); a folder for a history was
    "not a nerfels event recording (IsADirectoryError ...)"."""
    import numpy as np

    from nerfels.errors import DatasetError
    from nerfels.mining import MinedSet
    from nerfels.solve.events import Recorder, StageStart
    from nerfels.train.tsne import read_tsne

    rec = Recorder()
    rec.on_event(StageStart(stage="refine", config={}, T_query_ref=np.eye(4)))
    rng = np.random.default_rng(0)
    history = rec.save(tmp_path / "good.npz")
    np.savez_compressed(history, **dict(np.load(history)), noise=rng.random((64, 64)))  # members worth corrupting
    assert len(Recorder.load(history).events) == 1
    (tmp_path / "h").mkdir()
    broken = _broken_files(tmp_path / "h", history)
    expected = {"empty": "is empty, not a nerfels event recording",
                "folder": "is a folder, expected an event history file (.npz)"}.get(case, "not a nerfels event recording (")
    with pytest.raises(DatasetError) as info:
        Recorder.load(broken[case])
    assert str(info.value).startswith(f"{broken[case]}: {expected}")
    assert main(["record", "--history", str(broken[case]), "--out", str(tmp_path / "out.rrd")]) == 1
    err = capsys.readouterr().err
    assert err == f"nerfels record: error: {info.value}\n" and not (tmp_path / "out.rrd").exists()

    mined = tmp_path / "mined.npz"
    np.savez_compressed(mined, crops=rng.random((8, 32, 32, 3)))
    (tmp_path / "m").mkdir()
    broken = _broken_files(tmp_path / "m", mined)
    if case != "folder":  # MinedSet.load names the file NAME.npz beside NAME.json; a folder is "missing" there
        # (flipped bytes may spare the zip directory: then its one array is read and the others are missing)
        said = "could not be read as .npz \\(" + ("|is not a mined Nerfels file: arrays" if case == "corrupt" else "")
        with pytest.raises(DatasetError, match=rf"^{re.escape(str(broken[case]))}: ({said})"):
            MinedSet.load(broken[case])

    tsne = tmp_path / "t" / "model.tsne.npy"
    tsne.parent.mkdir()
    np.save(tsne, rng.random((300, 2)))
    data = tsne.read_bytes()
    if case == "folder":
        tsne.unlink()
        tsne.mkdir()
    else:
        tsne.write_bytes({"empty": b"", "truncated": data[:100], "corrupt": data[:64] + b"x" * 10}[case])
    with pytest.raises(DatasetError, match=rf"^{re.escape(str(tsne))}: (not a t-SNE .npy \(|expected \[300, 2\])"):
        read_tsne(tsne.parent / "model.pt", 300)


def _calls(tree):
    """``(dotted name, call node)`` of every call in ``tree`` whose callee is a dotted name."""
    import ast

    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            parts, f = [], node.func
            while isinstance(f, ast.Attribute):
                parts.append(f.attr)
                f = f.value
            if isinstance(f, ast.Name):
                yield ".".join([f.id, *reversed(parts)]), node


def test_no_reader_in_the_packages_can_unpickle():
    """Every torch.load passes weights_only=True, every np.load allow_pickle=False, and
    nothing calls pickle / joblib / dill loaders or torch.jit.load (a new reader that
    forgets it fails here)."""
    import ast

    root = Path(__file__).resolve().parents[2]
    files = sorted([*(root / "nerfels").rglob("*.py"), *(root / "nerfels_viz").rglob("*.py")])
    assert len(files) > 50
    seen = {"torch.load": 0, "np.load": 0}
    bad = []
    for path in files:
        for name, call in _calls(ast.parse(path.read_text(encoding="utf-8"))):
            kw = {k.arg: k.value for k in call.keywords}
            where = f"{path.relative_to(root)}:{call.lineno}"
            if name == "torch.load":
                seen[name] += 1
                if not (isinstance(kw.get("weights_only"), ast.Constant) and kw["weights_only"].value is True):
                    bad.append(f"{where} torch.load without weights_only=True")
            elif name in ("np.load", "numpy.load"):
                seen["np.load"] += 1
                if not (isinstance(kw.get("allow_pickle"), ast.Constant) and kw["allow_pickle"].value is False):
                    bad.append(f"{where} np.load without allow_pickle=False")
            elif name.split(".")[0] in ("pickle", "cPickle", "joblib", "dill", "shelve", "marshal") and \
                    name.split(".")[-1] in ("load", "loads", "open", "Unpickler"):
                bad.append(f"{where} {name}")
            elif name in ("torch.jit.load", "pd.read_pickle", "pandas.read_pickle"):
                bad.append(f"{where} {name}")
    assert not bad, bad
    # the readers this test is about exist (checkpoint, learned features; tsne, mined, cache, history)
    assert seen["torch.load"] >= 2 and seen["np.load"] >= 4, seen
