#!/usr/bin/env bash
# Reproduces docs/results.md §3.75 (session 17): `nerfels truth` on the three sequences, and its
# controls on the exact demo room.
#   OUT (runs/s17): where the runs go (OUT/NAME/truth.json, truth.png; OUT/NAME.time: /usr/bin/time -v);
#   the pairs files and the match caches are session 14's shared inputs (read-only; /work/runs9, /work/cache).
# Every run: one thread, nice -n 10, /usr/bin/time -v; a run whose truth.json exists is kept.
# Usage: bash scripts/results_truth17.sh   (from the repository root; prints §3.75's table at the end)
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/s17}
P=/work/runs9/pairs; C=/work/cache
mkdir -p "$OUT"

# tr NAME ARGS...: `nerfels truth ARGS --out OUT/NAME`, kept when OUT/NAME/truth.json exists
tr() {
  local name=$1; shift
  if [ -f "$OUT/$name/truth.json" ]; then echo "have $OUT/$name"; return; fi
  echo "$(date -u +%T) $OUT/$name"
  nice -n 10 /usr/bin/time -v -o "$OUT/$name.time" env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
    PYTHONPATH=$PWD "$PY" -m nerfels.cli truth "$@" --threads 1 --quiet --out "$OUT/$name" > "$OUT/$name.log" 2>&1
}

H=../shared/data/hololens-000; K=../shared/data/7scenes-redkitchen; R=/work/runs9/demo-room
tr holo22     $H --pairs $P/holo-22.csv     --match-cache $C/hololens-000-sift
tr holo150ok  $H --pairs $P/holo-150-ok.csv --match-cache $C/hololens-000-sift
tr holo40     $H --pairs $P/holo-40.csv     --match-cache $C/hololens-000-sift   # every pair, PnP's failures too
tr kitchen20  $K --pairs $P/kitchen-20.csv  --match-cache $C/7scenes-redkitchen-sift
tr room20     $R --pairs $P/synth-20.csv    --match-cache $C/demo-room-sift
# the controls on the exact room: gt matches with 0.5 px of independent query noise (the chi2
# test's own noise model; §3.32's control), and the depth-free selection on both sequences
tr room20-gt05 $R --pairs $P/synth-20.csv --features gt --keypoint-noise 0.5
tr holo22-tsel $H --pairs $P/holo-22.csv  --match-cache $C/hololens-000-sift --inliers truth
tr room20-tsel $R --pairs $P/synth-20.csv --match-cache $C/demo-room-sift --inliers truth
# the verdict calibrated for SIFT on the exact room: --chi2-scale from room20's own summary (the scale that
# brings its median chi2 to chi2_5's median), applied to the real sequences
S=$("$PY" -c "import json; print('%.4f' % json.load(open('$OUT/room20/truth.json'))['summary']['epipolar']['chi2_scale_to_median'])")
tr holo22-cal    $H --pairs $P/holo-22.csv     --match-cache $C/hololens-000-sift --chi2-scale $S
tr holo150ok-cal $H --pairs $P/holo-150-ok.csv --match-cache $C/hololens-000-sift --chi2-scale $S
tr kitchen20-cal $K --pairs $P/kitchen-20.csv  --match-cache $C/7scenes-redkitchen-sift --chi2-scale $S
tr room20-cal    $R --pairs $P/synth-20.csv    --match-cache $C/demo-room-sift --chi2-scale $S   # in-sample: the check of the scale

# the table of §3.75: one row per run (counts, medians over the decided pairs; CPU seconds)
table() {
  "$PY" - "$OUT" <<'PY'
import json, subprocess, sys
from pathlib import Path
out = Path(sys.argv[1])
f = lambda x, p=3: "–" if x is None else f"{x:.{p}f}"
print("| run | pairs | consistent / disputed / unknown | median chi2 (5 dof) | median LR | truth from the optimum R (deg) | its sigma (deg) | t direction (deg) | median \\|Sampson\\| truth / optimum (px) | with depth: disputed, median chi2 (6 dof), R (deg) / t (cm) | CPU s |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for name in ("holo22", "holo150ok", "holo40", "kitchen20", "room20", "room20-gt05", "holo22-tsel", "room20-tsel",
             "holo22-cal", "holo150ok-cal", "kitchen20-cal", "room20-cal"):
    p = out / name / "truth.json"
    if not p.exists():
        continue
    s = json.loads(p.read_text())["summary"]; e, r = s["epipolar"], s["reprojection"]
    c = e["counts"]
    cpu = subprocess.run(["bash", "-c", f"source scripts/runs.sh; cpu {out / name}"], capture_output=True, text=True).stdout.strip()
    rep = "–" if r is None else (f"{r['counts']['disputed']} of {sum(r['counts'].values())}, {f(r['median_chi2'], 1)}, "
                                 f"{f(r['median_r_deg'])} / {f(r['median_t_cm'], 2)}")
    print(f"| {name} | {s['pairs']} | {c['consistent']} / {c['disputed']} / {c['unknown']} | {f(e['median_chi2'], 1)} | "
          f"{f(e['median_lr'], 1)} | {f(e['median_r_deg'])} | {f(e['median_sigma_r_deg'])} | {f(e['median_t_dir_deg'], 2)} | "
          f"{f(e['median_median_px_truth'])} / {f(e['median_median_px_optimum'])} | {rep} | {cpu} |")
PY
}
table
