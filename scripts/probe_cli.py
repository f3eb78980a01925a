"""Run one ``nerfels`` command as a user would and say how it ended (docs/testing.md, session 17).

    python scripts/probe_cli.py NAME [--sigint SECONDS] [--timeout S] -- COMMAND ARGS...

Runs ``python -m nerfels.cli COMMAND ARGS...`` niced in a subprocess (this checkout first on
``PYTHONPATH``, or ``--pythonpath``) and prints one header line, ``## NAME: rc=R [TRACEBACK]
seconds``, then the last lines of its stderr (``--lines``, progress lines left out).  With
``--sigint S`` it sends SIGINT after ``S`` seconds, the child's SIGINT at its default: a
background job of a non-interactive shell inherits SIGINT ignored, so ``cmd & kill -INT $!``
does not test Ctrl-C at all.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("name")
    p.add_argument("--sigint", type=float, default=None, metavar="S", help="send SIGINT after S seconds")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds before the child is killed (default 120)")
    p.add_argument("--lines", type=int, default=3, help="stderr lines to print (default 3)")
    p.add_argument("--pythonpath", default=str(Path(__file__).resolve().parents[1]),
                   help="the tree to run (default: this checkout)")
    argv = sys.argv[1:]
    if "--" not in argv:
        p.error("give the command after --")
    cut = argv.index("--")  # split by hand: argparse's REMAINDER after a positional swallows the options
    args, command = p.parse_args(argv[:cut]), argv[cut + 1:]
    env = dict(os.environ, PYTHONPATH=args.pythonpath)

    def child_setup() -> None:  # Ctrl-C as at a terminal, whatever this process inherited
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.nice(10)

    t0 = time.time()
    # -P: no working folder first on sys.path, so --pythonpath decides which tree answers
    proc = subprocess.Popen([sys.executable, "-P", "-m", "nerfels.cli", *command], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env,
                            preexec_fn=child_setup)
    try:
        if args.sigint is not None:
            time.sleep(args.sigint)
            proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=args.timeout)
        rc: object = proc.returncode
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        rc = "TIMEOUT"
    lines = [ln for ln in err.splitlines() if ln.strip() and "it/s" not in ln]
    print(f"## {args.name}: rc={rc}{' TRACEBACK' if 'Traceback' in err else ''} {time.time() - t0:.1f}s")
    for ln in lines[-args.lines:]:
        print("   ", ln[:400])
    return 0


if __name__ == "__main__":
    sys.exit(main())
