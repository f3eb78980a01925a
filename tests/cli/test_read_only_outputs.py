"""Every writing command, pointed at a folder it may not write, says so in one line naming
the path it was given (never a temporary's name, never a traceback), exits 1 and leaves
the folder as it was (issue 24's probe: "a read-only output folder for every writing
command"; tried again in session 8).

The commands run in one child process as an unprivileged user: a mode does not refuse
root a write, so under root the child drops to uid/gid 65534 (``nobody``); the test
skips, saying why, when it cannot.  The child calls ``nerfels.cli.main`` once per
command and reports each exit status and stderr as a JSON line.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOBODY = 65534
P = ["--ref", "frame-000000", "--query", "frame-000010"]

# name -> (argv with {ro} for the read-only folder and {w} for a writable one, the path
# the error must name)
CASES = {
    "synth": (["synth", "{ro}/s", "--frames", "3", "--width", "40", "--height", "30", "--quiet"], "{ro}/s"),
    "pairs": (["pairs", "seq", "--out", "{ro}/p.csv", "--max-pairs", "2"], "{ro}/p.csv"),
    "mine": (["mine", "seq", "--out", "{ro}/mined"], "{ro}/mined.npz"),
    "train": (["train", "seq", "--out", "{ro}/m.pt", "--iters", "1", "--quiet"], "{ro}/m.pt"),  # before mining
    "eval": (["eval", "seq", "--pairs", "pairs.csv", "--method", "pnp", "--features", "gt", "--out", "{ro}/ev",
              "--no-progress"], "{ro}/ev"),
    "eval --match-cache": (["eval", "seq", "--pairs", "pairs.csv", "--method", "pnp", "--features", "gt", "--out",
                            "{w}/ev-mc", "--match-cache", "{ro}/mc", "--no-progress"], "{ro}/mc"),
    "eval --inversion-cache": (["eval", "seq", "--pairs", "pairs.csv", "--method", "pnp", "--features", "gt",
                                "--out", "{w}/ev-ic", "--inversion-cache", "{ro}/sub/ic", "--no-progress"],
                               "{ro}/sub/ic"),
    "compare": (["compare", "ev1", "ev1", "--out", "{ro}/cmp"], "{ro}/cmp"),
    "solve --save-history": (["solve", "seq", *P, "--method", "pnp", "--features", "gt", "--save-history",
                              "{ro}/h.npz"], "{ro}/h.npz"),
    "solve --record": (["solve", "seq", *P, "--method", "pnp", "--features", "gt", "--record", "{ro}/r.rrd"],
                       "{ro}/r.rrd"),
    "record": (["record", "seq", *P, "--method", "pnp", "--features", "gt", "--out", "{ro}/r.rrd"], "{ro}/r.rrd"),
    "basin": (["basin", "seq", *P, "--method", "planar", "--features", "gt", "--grid", "1", "--per-cell", "1",
               "--option", "iters=2", "--out", "{ro}/b"], "{ro}/b"),
    "basin --record": (["basin", "seq", *P, "--method", "planar", "--features", "gt", "--grid", "1", "--per-cell",
                        "1", "--option", "iters=2", "--out", "{w}/b", "--record", "{ro}/b.rrd"], "{ro}/b.rrd"),
    "demo": (["demo", "--out", "{ro}/demo", "--headless", "--quiet"], "{ro}/demo"),
}

CHILD = textwrap.dedent("""
    import contextlib, io, json, sys
    from nerfels.cli import main
    for name, argv in json.loads(sys.argv[1]):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc = main(argv)
            except BaseException as exc:  # what escaped main: a traceback a user would see
                import traceback
                err.write("Traceback (escaped main)\\n" + traceback.format_exc())
                rc = -1
        print("@@report " + json.dumps({"name": name, "rc": rc, "err": err.getvalue()}), flush=True)
""")


def _launchers() -> list[tuple[list[str], dict]]:
    """Ways to start this Python as a user a folder's mode binds: (argv prefix,
    subprocess keyword arguments), in the order tried.  Not root: this process's user.
    Root: ``subprocess``'s own ``user=``; else ``setpriv``, which drops the user while
    still allowed to find an interpreter installed under a private folder (here
    ``/root/.pyenv``; the child then reads whatever libraries the unprivileged user can)."""
    if os.geteuid() != 0:
        return [([sys.executable], {})]
    out = [([sys.executable], {"user": NOBODY, "group": NOBODY, "extra_groups": []})]
    if shutil.which("setpriv"):
        out.append((["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups", sys.executable], {}))
    return out


@pytest.fixture(scope="module")
def work():
    """A world-readable folder (pytest's own tmp folders are private to root) holding a
    30-frame 96x72 synthetic sequence (one that mines), a pairs file and one evaluation; ``ro`` (mode 555,
    owned by another user than the child's) and ``w`` (the child's)."""
    from nerfels.cli import main
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    base = Path(tempfile.mkdtemp(prefix="nerfels-ro-"))
    try:
        os.chmod(base, 0o755)
        write_synthetic_sequence(base / "seq", SynthConfig(frames=30, width=96, height=72), progress=False)
        (base / "pairs.csv").write_text("ref,query,overlap,rot_deg,trans_m\n"
                                        "frame-000000,frame-000010,0.74,14.5,0.8\n")
        assert main(["eval", str(base / "seq"), "--pairs", str(base / "pairs.csv"), "--method", "pnp",
                     "--features", "gt", "--out", str(base / "ev1"), "--no-progress"]) == 0
        for name in ("ro", "w", "home"):
            (base / name).mkdir()
        for p in base.rglob("*"):
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
        os.chmod(base / "ro", 0o555)
        if os.geteuid() == 0:
            for name in ("w", "home"):
                os.chown(base / name, NOBODY, NOBODY)
        why = []
        for argv, kwargs in _launchers():
            try:
                probe = subprocess.run([*argv, "-c", "import nerfels.cli"], cwd=base, capture_output=True, text=True,
                                       env={**os.environ, "PYTHONPATH": str(ROOT), "HOME": str(base / "home")},
                                       timeout=120, **kwargs)
            except OSError as exc:
                why.append(f"{argv[0]}: {exc}")
                continue
            if probe.returncode == 0:
                break
            why.append(f"{argv[0]}: {probe.stderr.strip().splitlines()[-1:]}")
        else:
            pytest.skip(f"uid {NOBODY} cannot run this Python and tree, and root ignores a folder's mode, so a "
                        f"read-only folder cannot be tried ({'; '.join(why)})")
        yield base, argv, kwargs
    finally:
        os.chmod(base / "ro", 0o755) if (base / "ro").exists() else None
        shutil.rmtree(base, ignore_errors=True)


@pytest.mark.timeout(400)
def test_every_writing_command_names_the_read_only_folder_in_one_line(work):
    work, launcher, kwargs = work
    names = list(CASES)
    argvs = [[n, [a.format(ro="ro", w="w") for a in CASES[n][0]]] for n in names]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HOME": str(work / "home"), "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    proc = subprocess.run([*launcher, "-c", CHILD, json.dumps(argvs)], cwd=work, capture_output=True, text=True,
                          env=env, timeout=380, **kwargs)
    assert proc.returncode == 0, proc.stderr[-3000:]
    reports = [json.loads(line[len("@@report "):]) for line in proc.stdout.splitlines()
               if line.startswith("@@report ")]
    assert [r["name"] for r in reports] == names, proc.stdout[-2000:]
    bad = {}
    for name, rep in zip(names, reports):
        command = CASES[name][0][0]
        given = CASES[name][1].format(ro="ro", w="w")
        # the path as given, or made absolute: either names it
        want = {f"nerfels {command}: error: {p}: Permission denied" for p in (given, work / given)}
        errors = [ln for ln in rep["err"].splitlines() if ": error: " in ln]
        if rep["rc"] != 1 or "Traceback" in rep["err"] or len(errors) != 1 or errors[0] not in want:
            bad[name] = (rep["rc"], rep["err"][-600:])
    assert not bad, bad
    assert list((work / "ro").iterdir()) == []  # nothing half-written, no temporary left
    # A cache folder it cannot write stops the run before any pair (no results, no folder).
    assert not (work / "w" / "ev-mc").exists() and not (work / "w" / "ev-ic").exists()
