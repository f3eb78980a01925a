"""SIGTERM or SIGINT to `nerfels record` mid-solve (planar, the paper's Adam, 10000
iterations, pair frame-000000 -> frame-000010): wall seconds from the signal to the
"interrupted" line and to the exit, CPU seconds the process spent after the signal, the
load average, what is left in OUTDIR (docs/testing.md, "The probe, tried again (session 8)").

    python scripts/record_signal_timing.py DATASET OUTDIR N [SIGTERM|SIGINT] [record flags...]

AFTER (environment, default 2): seconds into the solve the signal is sent.  OUTDIR must
be empty (on a full tmpfs for the full-disk case)."""
import os, signal, subprocess, sys, time, threading, json
import psutil
seq, outdir, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
sig = getattr(signal, sys.argv[4]) if len(sys.argv) > 4 else signal.SIGTERM
extra = sys.argv[5:]
for i in range(n):
    out = os.path.join(outdir, f"r{i}.rrd")
    cmd = [sys.executable, "-m", "nerfels.cli", "record", seq, "--ref", "frame-000000", "--query", "frame-000010",
           "--method", "planar", "--features", "gt", "--threads", "1", "--option", "preset=paper",
           "--option", "iters=10000", "--out", out, *extra]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines = []
    def reader():
        for line in p.stderr:
            lines.append((time.monotonic(), line.rstrip()))
    th = threading.Thread(target=reader, daemon=True); th.start()
    ps = psutil.Process(p.pid)
    t_end = time.monotonic() + 120
    while not any(f.endswith(".tmp") for f in os.listdir(outdir)) and time.monotonic() < t_end:
        time.sleep(0.05)
    time.sleep(float(os.environ.get("AFTER", "2")))
    c0 = ps.cpu_times(); cpu0 = c0.user + c0.system
    t0 = time.monotonic(); load = os.getloadavg()[0]
    p.send_signal(sig)
    _, status, ru = os.wait4(p.pid, 0)
    t1 = time.monotonic(); th.join(2)
    cpu1 = ru.ru_utime + ru.ru_stime
    msg = [t for t, l in lines if "interrupted" in l]
    left = [f for f in os.listdir(outdir)]
    print(json.dumps({"sig": signal.Signals(sig).name, "rc": os.waitstatus_to_exitcode(status), "load": round(load, 1),
                      "wall_to_line": round(msg[0] - t0, 2) if msg else None, "wall_to_exit": round(t1 - t0, 2),
                      "cpu_after_signal": round(cpu1 - cpu0, 2),
                      "disk_full_before_signal": any("No space" in l for t, l in lines if t < t0), "left": left,
                      "last": lines[-1][1][:150] if lines else ""}), flush=True)
    for f in left: os.remove(os.path.join(outdir, f))
