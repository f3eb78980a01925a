"""Ctrl-C at a random moment of `nerfels solve ... --record R.rrd --save-history H.npz`, N
times: does any try end in a native abort (SIGABRT, "terminate called") instead of exit 130?
(docs/testing.md, "Session 18: outputs kept, near misses", item 5.)

    python scripts/sigint_abort.py DATASET OUTDIR N [LO HI] > tries.jsonl

Each try solves DATASET's pair 0 -> 4 (planar, Adam, 10000 iterations, gt features) into
OUTDIR/r.rrd and OUTDIR/h.npz (written once first, so that a try must leave them as they
were: their md5 is checked after every try) and is sent SIGINT after a uniform LO..HI seconds
(default 2..20: the imports, the scene's logging and the solve), seeded by the try's
index.  The child starts with SIGINT at its default (a background job of a non-interactive
shell ignores it, and Python then installs no KeyboardInterrupt handler) and with
PYTHONFAULTHANDLER=1, so an abort prints the Python stack it happened in.  One JSON line
per try: rc, the seconds, whether the stderr says "terminate called", its last lines."""
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time

seq, outdir, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
lo, hi = (float(sys.argv[4]), float(sys.argv[5])) if len(sys.argv) > 5 else (2.0, 20.0)
os.makedirs(outdir, exist_ok=True)
# OVERWRITE=0: a tree from before session 18, whose solve has no --overwrite (and replaces anyway)
OVERWRITE = os.environ.get("OVERWRITE", "1") != "0"
rrd, npz = os.path.join(outdir, "r.rrd"), os.path.join(outdir, "h.npz")


def cmd(iters: int, overwrite: bool) -> list[str]:
    return ["nice", "-n", "10", sys.executable, "-m", "nerfels.cli", "solve", seq, "--ref", "0", "--query", "4",
            "--features", "gt", "--method", "planar", "--option", f"iters={iters}", "--option", "solver=adam",
            "--threads", "1", "--record", rrd, "--save-history", npz] + (
                ["--overwrite"] if overwrite and OVERWRITE else [])


def md5(path: str) -> str | None:
    return hashlib.md5(open(path, "rb").read()).hexdigest() if os.path.exists(path) else None


if not (os.path.exists(rrd) and os.path.exists(npz)):
    subprocess.run(cmd(20, True), check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
before = (md5(rrd), md5(npz))
env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
for i in range(n):
    after = random.Random(i).uniform(lo, hi)
    p = subprocess.Popen(cmd(10000, True), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.monotonic()
    try:
        p.wait(after)
    except subprocess.TimeoutExpired:
        # nice is the child; it exec()s python, so the pid is the interpreter's
        os.kill(p.pid, signal.SIGINT)
    t1 = time.monotonic()
    err = p.communicate(timeout=120)[1]
    rc = p.returncode
    left = sorted(f for f in os.listdir(outdir) if f.endswith(".tmp"))
    print(json.dumps({"try": i, "after_s": round(after, 2), "rc": rc, "exit_s": round(time.monotonic() - t1, 2),
                      "abort": "terminate called" in err or rc in (-6, 134),
                      "unchanged": (md5(rrd), md5(npz)) == before,
                      "tmp_left": left, "tail": err.strip().splitlines()[-12:]}), flush=True)
