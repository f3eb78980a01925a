"""A real full disk (a 4 MiB tmpfs, filled): one line naming the file or the --out the
user gave, no traceback, no temporary left (issue 24's probe: `train` on a full disk was
torch's "unexpected pos" RuntimeError traceback, `eval` after results.json named
"output"; tried again in session 8).  Skips, saying why, where a tmpfs cannot be
mounted (not root, or no CAP_SYS_ADMIN: ``full_disk``, tests/conftest.py)."""

from __future__ import annotations

import errno

import pytest

from nerfels.cli import file_problem, main
from tests.helpers import fill_disk


def test_a_checkpoint_on_a_full_disk_is_an_oserror_naming_it(full_disk):
    import torch

    from nerfels.train.checkpoint import write_checkpoint_file

    full = full_disk
    fill_disk(full, 200 * 1024)
    path = full / "m.pt"
    with pytest.raises(OSError) as info:
        write_checkpoint_file(path, {"weights": torch.zeros(1_000_000)})  # 4 MB into 200 KiB
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert file_problem(info.value) == f"{path}: No space left on device (disk full)"
    assert sorted(p.name for p in full.iterdir()) == ["filler"]  # no .tmp, no m.pt


def test_eval_after_results_on_a_full_disk_names_its_out(full_disk, tmp_path, capsys):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = tmp_path / "seq"
    write_synthetic_sequence(seq, SynthConfig(frames=30, width=96, height=72), progress=False)
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("ref,query,overlap,rot_deg,trans_m\nframe-000000,frame-000010,0.74,14.5,0.8\n")
    full = full_disk
    fill_disk(full, 24 * 1024)  # results.json (about 2.5 KB) fits, curves.png (about 40 KB) does not
    out = full / "ev"
    assert main(["eval", str(seq), "--pairs", str(pairs), "--method", "pnp", "--features", "gt", "--out", str(out),
                 "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    # curves.png is written atomically (nerfels.atomic), so the line names that file under --out
    assert err.strip().splitlines()[-1] == f"nerfels eval: error: {out / 'curves.png'}: No space left on device (disk full)"
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
