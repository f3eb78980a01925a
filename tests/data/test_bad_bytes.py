"""Bad bytes on disk: a pairs CSV that is not UTF-8 (or not CSV), truncated JPEG/PNG
colour and depth files.  Each is a DatasetError naming the file (issue #13, items 4, 6),
and through the CLI one line on stderr, never a traceback."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from nerfels.cli import main
from nerfels.data import open_sequence
from nerfels.data.io import check_complete, read_color, read_depth_raw
from nerfels.data.pairs import PairRecord, read_pairs_csv, write_pairs_csv
from nerfels.errors import DatasetError

from .test_readers import depth_pattern, rgb_pattern, write_sevenscenes

HEADER = "ref,query,overlap,rot_deg,trans_m\n"


def test_pairs_csv_not_utf8_names_file_line_and_offset(tmp_path):
    path = tmp_path / "pairs.csv"
    good = (HEADER + "frame-000000,frame-000001,0.5,10,0.3\n").encode()
    path.write_bytes(good + b"fr\xe9me-000000,frame-000002,0.5,10,0.3\n")  # Latin-1 e-acute
    with pytest.raises(DatasetError, match=rf"line 3: not UTF-8 text \(byte 0xe9 at offset {len(good) + 2}\)") as exc:
        read_pairs_csv(path)
    assert exc.value.path == path and str(path) in str(exc.value)
    path.write_bytes(b"\xff\xfe" + HEADER.encode("utf-16-le"))  # a UTF-16 export
    with pytest.raises(DatasetError, match=r"line 1: not UTF-8 text \(byte 0xff at offset 0\)"):
        read_pairs_csv(path)


def test_pairs_csv_with_bom_reads_and_bad_csv_is_named(tmp_path):
    path = tmp_path / "pairs.csv"
    path.write_bytes(b"\xef\xbb\xbf" + (HEADER + "a,b,0.5,10,0.3\n").encode())  # spreadsheet BOM
    assert read_pairs_csv(path) == [PairRecord("a", "b", 0.5, 10.0, 0.3)]
    path.write_text(HEADER + "a,b,0.5,10,0.3\n" + "c," + "x" * 200_000 + ",0.5,10,0.3\n")
    with pytest.raises(DatasetError, match=r"line 3: not a valid CSV row \(field larger than field limit"):
        read_pairs_csv(path)


def _truncate(path, keep: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


@pytest.mark.parametrize("suffix", [".jpg", ".png"])
def test_truncated_colour_is_refused(tmp_path, suffix):
    path = tmp_path / f"c{suffix}"
    rgb = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), rgb)
    assert read_color(path).shape == (48, 64, 3)  # the whole file reads
    check_complete(path)
    _truncate(path, 0.6)
    kind = "JPEG: no end-of-image marker" if suffix == ".jpg" else "PNG: no IEND chunk"
    with pytest.raises(DatasetError, match=f"truncated {kind}") as exc:
        read_color(path)
    assert exc.value.path == path


def test_truncated_jpeg_is_what_opencv_accepts(tmp_path):
    # The reason for the check: OpenCV decodes a cut JPEG as a whole image (grey tail).
    path = tmp_path / "c.jpg"
    assert cv2.imwrite(str(path), np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8))
    _truncate(path, 0.7)
    assert cv2.imread(str(path), cv2.IMREAD_COLOR) is not None
    with pytest.raises(DatasetError, match="truncated JPEG"):
        read_color(path)


def test_padding_after_the_end_marker_is_accepted(tmp_path):
    path = tmp_path / "c.jpg"
    assert cv2.imwrite(str(path), rgb_pattern(3))
    path.write_bytes(path.read_bytes() + b"\x00" * 100)  # some writers pad to a block
    np.testing.assert_array_equal(read_color(path).shape, rgb_pattern(3).shape)


def test_truncated_depth_png_is_refused(tmp_path):
    path = tmp_path / "d.png"
    assert cv2.imwrite(str(path), depth_pattern(0))
    np.testing.assert_array_equal(read_depth_raw(path), depth_pattern(0))
    path.write_bytes(path.read_bytes()[:-12])  # only the IEND chunk missing
    with pytest.raises(DatasetError, match="truncated PNG: no IEND chunk") as exc:
        read_depth_raw(path)
    assert exc.value.path == path


def test_truncated_real_jpeg_is_refused(shared_data, tmp_path):
    src = shared_data / "7scenes-redkitchen" / "frame-000000.color.jpg"
    dst = tmp_path / src.name
    shutil.copy(src, dst)
    assert read_color(dst).shape == (480, 640, 3)
    _truncate(dst, 0.95)
    with pytest.raises(DatasetError, match="truncated JPEG"):
        read_color(dst)


def test_a_truncated_frame_of_a_sequence_fails_at_load_naming_it(tmp_path):
    write_sevenscenes(tmp_path / "seq")
    bad = tmp_path / "seq" / "frame-000002.depth.png"
    _truncate(bad, 0.5)
    seq = open_sequence(tmp_path / "seq")
    seq[0]
    with pytest.raises(DatasetError, match="truncated PNG") as exc:
        seq[1]
    assert exc.value.path == bad


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("badbytes")
    seq = write_synthetic_sequence(root / "seq", SynthConfig(frames=2, width=40, height=30), progress=False)
    return root, seq


def _one_line_error(capsys, command: str, *needles: str) -> None:
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"nerfels {command}: error:") and len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err


def test_cli_eval_non_utf8_pairs_is_one_line(synth, capsys):
    root, seq = synth
    pairs = root / "latin1.csv"
    pairs.write_bytes((HEADER + "frame-000000,frame-000001,0.5,10,0.3\n").encode() + b"\xe9\n")
    out = root / "run"
    assert main(["eval", str(seq), "--pairs", str(pairs), "--features", "gt", "--out", str(out), "--no-progress"]) == 1
    _one_line_error(capsys, "eval", str(pairs), "line 3: not UTF-8")
    assert not (out / "results.json").exists()


def test_cli_eval_infinite_ransac_threshold_is_refused(synth, capsys):
    root, seq = synth
    pairs = root / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord("frame-000000", "frame-000001", 0.5, 10.0, 0.3)])
    for value, why in (("inf", "must be finite"), ("nan", "not NaN"), ("-inf", "must be finite")):
        out = root / f"run-{value}"
        argv = ["eval", str(seq), "--pairs", str(pairs), "--features", "gt", "--out", str(out), "--no-progress",
                "--option", f"ransac_px={value}"]
        assert main(argv) == 1
        _one_line_error(capsys, "eval", "ransac_px", why)
        assert not (out / "results.json").exists()
