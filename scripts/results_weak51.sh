#!/usr/bin/env bash
# Reproduces docs/results.md §3.53 (session 13): issue 20's goal 4 (the weak-keypoint regime,
# `--option features_resize_max=135 --option features_max_keypoints=64`) on all 51 pairs PnP solves
# in /work/runs9/pairs/holo-150.csv, beside §3.48 part 4's saved runs (SAVED, read-only).
#   OUT (runs/s13): where the runs and the comparisons go;
#   SAVED (/work/runs12-saved/secantpatch/s12): §3.48's runs: weak150/{pnp-solved,simulated-kp,
#     nerfels-cov-n12-chi2}, weak150-solved.csv (the 51 solves), weak/ (the 23 of holo-150-first60);
#   INV: a private copy of §3.48's inversion cache (that of /work/cache/inv-hololens-weak plus the
#     28 pairs §3.48 inverted; an inversion cache is written to).
#   PARTS ("1 2a 3 2b"): which parts to run.
# Every eval: scripts/runs.sh's ev (one thread, nice -n 10, /usr/bin/time -v; a complete run is kept).
# Usage: bash scripts/results_weak51.sh            (from the repository root)
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/s13}; SAVED=${SAVED:-/work/runs12-saved/secantpatch/s12}; INV=${INV:-$OUT/inv-hololens-weak}
PARTS=${PARTS:-"1 2a 3 2b"}
mkdir -p "$OUT/weak150"
[ -d "$INV" ] || cp -r "$SAVED/inv-hololens-weak" "$INV"
compare() { nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite "$@" --bootstrap 2000 > /dev/null; }
W="../shared/data/hololens-000 --features sift --option features_resize_max=135 --option features_max_keypoints=64 --match-cache /work/cache/hololens-000-sift-weak --workers 1 --threads 1 --no-progress"
NM="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache $INV --option strategy=coverage --option n_select=12 --option photo_weight=chi2"
S="--pairs $SAVED/weak150-solved.csv"; Wk=$OUT/weak150
# the saved runs, linked beside ours (read-only)
for r in pnp-solved simulated-kp nerfels-cov-n12-chi2; do ln -sfn "$SAVED/weak150/$r" "$Wk/$r"; done

# part 1: the secant nerfels of §3.48 part 3 (`-sec`: lm_fd_schedule=0.004,0.001, i.e. two secant LM
# stages over 4 then 1 mm, then the exact solve) on the 51 pairs
if [[ " $PARTS " == *" 1 "* ]]; then
ev $Wk/pnp-solved-here $W $S --method pnp          # PnP re-run: must give the saved 51 poses bit for bit
ev $Wk/nerfels-cov-n12-chi2-sec $W $S $NM --option lm_fd_schedule=0.004,0.001
compare $Wk/{pnp-solved,simulated-kp,nerfels-cov-n12-chi2,nerfels-cov-n12-chi2-sec} --baseline $Wk/pnp-solved --out $OUT/cmp-weak150-pnp
compare $Wk/{simulated-kp,nerfels-cov-n12-chi2,nerfels-cov-n12-chi2-sec} --baseline $Wk/simulated-kp --line 1 --out $OUT/cmp-weak150-sim
compare $Wk/nerfels-cov-n12-chi2{,-sec} --baseline $Wk/nerfels-cov-n12-chi2 --out $OUT/cmp-weak150-sec-vs-plain
fi

# part 2: two variants that attack the cause of §3.48 (the Nerfels' own photometric minimum lies
# 0.81 deg from the truth), plain LM as in the plain run, each against PnP, simulated and the plain run.
#   2a chi2+terms: chi2's inflation raised until the photometric and the keypoints' shifts agree within
#     their covariances (solve.calibration; the start's error cancels in their difference to first
#     order), so a photometric minimum that disagrees with the keypoints is weighed down, pair by pair.
#     Estimated at the start only (photo_weight_passes=1): §3.28 found that its second estimate, where
#     the first solve ends, charges any move away from PnP.
#   baked-colour (the MLP's density with the grid's colour, whose smoothed minimum lay nearer the truth
#     on the exact room, §3.46) is timed on one pair beside the plain run (also a check that main
#     reproduces the saved plain run on that pair); at its cost it could not run on the 51 pairs here.
#   2b guard=terms: the same test as chi2+terms made a decision (docs/results.md §3.35): where the
#     photometric shift at the start disagrees with the keypoints' beyond their covariances, PnP's pose
#     is kept unsolved; where they agree, the chi2 solve.
TERMS="${NM/photo_weight=chi2/photo_weight=chi2+terms} --option photo_weight_passes=1"
if [[ " $PARTS " == *" 2a "* ]]; then
head -2 "$SAVED/weak150-solved.csv" > $OUT/weak150-first1.csv
mkdir -p $OUT/time1
ev $OUT/time1/nerfels-cov-n12-chi2 $W --pairs $OUT/weak150-first1.csv $NM
ev $OUT/time1/nerfels-cov-n12-chi2-bc $W --pairs $OUT/weak150-first1.csv $NM --option renderer=baked-colour
ev $Wk/nerfels-cov-n12-chi2terms $W $S $TERMS
fi
if [[ " $PARTS " == *" 2b "* ]]; then
ev $Wk/nerfels-cov-n12-chi2-guard $W $S $NM --option guard=terms
fi
if [[ " $PARTS " == *" 2a "* || " $PARTS " == *" 2b "* ]]; then
V=""; for r in nerfels-cov-n12-chi2terms nerfels-cov-n12-chi2-guard; do
  grep -q '"complete": true' $Wk/$r/results.json 2>/dev/null && V="$V $Wk/$r"; done
compare $Wk/pnp-solved $V --baseline $Wk/pnp-solved --out $OUT/cmp-weak150-var-pnp
compare $Wk/simulated-kp $V --baseline $Wk/simulated-kp --line 1 --out $OUT/cmp-weak150-var-sim     # Holm over the variants' rows
compare $Wk/nerfels-cov-n12-chi2 $V --baseline $Wk/nerfels-cov-n12-chi2 --out $OUT/cmp-weak150-var-vs-plain
fi

# part 3: simulated (the goal's reference) with the same secant schedule as part 1
if [[ " $PARTS " == *" 3 "* ]]; then
ev $Wk/simulated-kp-sec $W $S --method simulated --option lm_fd_schedule=0.004,0.001
compare $Wk/{pnp-solved,simulated-kp,simulated-kp-sec} --baseline $Wk/pnp-solved --out $OUT/cmp-weak150-simsec-pnp
compare $Wk/simulated-kp-sec $Wk/nerfels-cov-n12-chi2-sec --baseline $Wk/simulated-kp-sec --line 1 --out $OUT/cmp-weak150-vs-simsec
fi

# the cause, pair by pair: each run's pairs nearer than PnP, split by whether PnP's own error exceeds
# the Nerfels' photometric minimum's distance from the truth (§3.33 part 3: 0.806 deg / 3.98 cm)
R=""; for r in simulated-kp simulated-kp-sec nerfels-cov-n12-chi2 nerfels-cov-n12-chi2-sec nerfels-cov-n12-chi2terms nerfels-cov-n12-chi2-guard; do
  grep -q '"complete": true' $Wk/$r/results.json 2>/dev/null && R="$R $Wk/$r"; done
"$PY" - $Wk/pnp-solved $R > $OUT/split.txt <<'SPLIT'
# Per run: nearer than PnP, split by whether PnP's own error exceeds the Nerfels' photometric minimum's
# distance from the truth (§3.33 part 3: 0.806 deg / 3.98 cm on holo-22); medians of the per-pair change.
import json, sys
from math import comb
import numpy as np
def sign_p(k, n):
    if n == 0: return 1.0
    m = min(k, n - k); return min(1.0, 2 * sum(comb(n, i) for i in range(m + 1)) / 2 ** n)
pnp, *runs = sys.argv[1:]
P = {(p["ref"], p["query"]): p for p in json.load(open(pnp + "/results.json"))["pairs"] if p["status"] == "ok"}
for run in runs:
    Q = {(p["ref"], p["query"]): p for p in json.load(open(run + "/results.json"))["pairs"]}
    out = [run.rstrip("/").split("/")[-1]]
    for key, cut, scale, unit in (("r_err_deg", 0.806, 1, "deg"), ("t_err_m", 0.0398, 100, "cm")):
        for side, sel in (("PnP above", lambda e: e > cut), ("PnP below", lambda e: e <= cut)):
            ks = [k for k in P if sel(P[k][key])]
            near = sum(Q[k]["status"] == "ok" and Q[k][key] < P[k][key] for k in ks)
            d = [(Q[k][key] - P[k][key]) * scale for k in ks if Q[k]["status"] == "ok"]
            out.append(f"{unit} {side}: nearer {near} of {len(ks)} (sign p {sign_p(near, len(ks)):.2g}), median change {np.median(d):+.3f}")
    print(" | ".join(out))
SPLIT
# main against §3.48's secant run (main 73525d5) on the 23 pairs both hold
grep -q '"complete": true' $Wk/nerfels-cov-n12-chi2-sec/results.json 2>/dev/null && "$PY" - $SAVED/weak/nerfels-cov-n12-chi2-sec $Wk/nerfels-cov-n12-chi2-sec > $OUT/sec-73525d5-vs-main.txt <<'REPRO'
import json, sys
import numpy as np
a = {(p["ref"], p["query"]): p for p in json.load(open(sys.argv[1] + "/results.json"))["pairs"]}
b = {(p["ref"], p["query"]): p for p in json.load(open(sys.argv[2] + "/results.json"))["pairs"]}
ks = [k for k in a if k in b]
same = sum(np.array_equal(a[k]["T_query_ref"], b[k]["T_query_ref"]) for k in ks)
dR = np.array([b[k]["r_err_deg"] - a[k]["r_err_deg"] for k in ks]); dt = np.array([100 * (b[k]["t_err_m"] - a[k]["t_err_m"]) for k in ks])
print(f"{len(ks)} pairs in both, {same} poses bit for bit; |dR| median {np.median(abs(dR)):.4f} max {abs(dR).max():.3f} deg, "
      f"|dt| median {np.median(abs(dt)):.3f} max {abs(dt).max():.2f} cm; moved > 0.01 deg: {int((abs(dR) > 0.01).sum())}; "
      f"median R {np.median([a[k]['r_err_deg'] for k in ks]):.3f} -> {np.median([b[k]['r_err_deg'] for k in ks]):.3f} deg, "
      f"t {100*np.median([a[k]['t_err_m'] for k in ks]):.2f} -> {100*np.median([b[k]['t_err_m'] for k in ks]):.2f} cm")
REPRO
echo "done: $OUT/cmp-*/table.md" >&2
