#!/usr/bin/env bash
# docs/results.md §3.76 (session 17, helper left17): the rows sessions 16's §3.71 and §3.72 left "not run".
#   PARTS (default "check chi2 plain khyb plain51 mlp mlppnp report"; resumable: a complete run is kept):
#     check  the saved runs used as baselines on today's tree, first 3 pairs: §3.72's `chi2` run (weak),
#            session 14's `simulated-kp` (weak), session 15's redkitchen K-nrf24-bp-gt and K-sim24-bp-gt,
#            and (for mlp) holo-22's nrf24-bp-gt; `samepose` prints the largest |dT| to the saved poses;
#     chi2   §3.72's `photo_weight=chi2` row (24 coverage + bp, the defaults otherwise) on the 22 weak pairs
#            it lacked (the 51 minus runs/s16/weak150-half6.csv's 29), the exact command, then joined with
#            session 16's 29 (scripts/join_runs.py; the parts' configs differ only in model_path, the same
#            tracked assets/models/hololens-000/model.pt in another worktree) into the 51-pair row;
#     plain  §3.72's plain twin: 24 coverage Nerfels in the defaults without bp, on §3.72's 29 pairs first;
#     plain51 the same resumed to all 51 (run after khyb, so that a cut for time falls on it);
#     khyb   §3.71's hybrids (geometry=depth, appearance=reference, both) on redkitchen kitchen-20, 24 + bp,
#            photometric only from the truth (GT), against session 15's K-nrf24-bp-gt / K-sim24-bp-gt;
#     mlp    renderer=mlp on holo-22 GT (24 + bp) against the baked default (session 15's nrf24-bp-gt); ~190 s
#            a pair at this load (~9x the bake's), so session 17 cut it at the deadline (SIGINT: the pairs
#            done are kept; rerun to resume);
#     mlppnp the same from PnP (photometric only, no --start) on holo-22's rows 2-4 (cut for time);
#     report every comparison over the runs that are complete (runs/l17/cmp-*), the medians, the ends apart.
# Every eval through scripts/runs.sh's ev (one worker, one thread, nice -n 10, /usr/bin/time -v).
#   bash scripts/results_left17.sh [PART ...]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/l17}
WHAT=${*:-check chi2 plain khyb plain51 mlp mlppnp report}
has() { [[ " $WHAT " == *" $1 "* ]]; }
P=/work/runs9/pairs; B=/work/runs9/base
S16=/work/runs16-saved/weak16/s16; S14=/work/runs14-saved/nselweak/s14/weak150
S15K=/work/runs15-saved/bstK/bK; S15H=/work/runs15-saved/bstH/bH
Wk=$OUT/weak150; K=$OUT/kitchen; H=$OUT/holo22; mkdir -p "$Wk" "$K" "$H"
BP="--option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"
# the weak regime, as §3.72 (scripts/results_weak16.sh)
PAIRS=$P/weak150-solved.csv
W="../shared/data/hololens-000 --features sift --option features_resize_max=135 --option features_max_keypoints=64 --match-cache /work/cache/hololens-000-sift-weak --workers 1 --threads 1 --no-progress"
NM="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens-weak"
COV24="--option strategy=coverage --option n_select=24"
CHI2="$NM $COV24 $BP --option photo_weight=chi2"
# redkitchen kitchen-20, as session 15's bstK (scripts/results_bstK.sh)
KD="../shared/data/7scenes-redkitchen --match-cache /work/cache/7scenes-redkitchen-sift --workers 1 --threads 1 --no-progress --features sift"
KN="--method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache /work/cache/inv-kitchen --option n_select=24 $BP $GT"
# holo-22, as §3.71
HD="../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
HN="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens --option n_select=24 $BP $GT"
for r in pnp-solved simulated-kp simulated-cov-n24; do ln -sfn "$S14/$r" "$Wk/s14-$r"; done
for r in nerfels-bp nerfels-cov24-bp simulated-cov24-bp nerfels-cov24-bp-gt simulated-cov24-bp-gt; do ln -sfn "$S16/weak150/$r" "$Wk/s16-$r"; done
ln -sfn "$S16/weak150/nerfels-cov24-bp-chi2" "$Wk/s16-chi2-half29"
awk -F, 'NR <= 7 || NR % 2 == 0' $PAIRS > "$OUT/weak150-half6.csv"   # §3.72's 29 (results_weak16.sh's rule)
"$PY" - "$PAIRS" "$OUT/weak150-half6.csv" "$OUT/weak150-other22.csv" <<'EOF'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
half = {(r["ref"], r["query"]) for r in csv.DictReader(open(sys.argv[2]))}
with open(sys.argv[3], "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0])); w.writeheader()
    w.writerows(r for r in rows if (r["ref"], r["query"]) not in half)
EOF
head -4 $PAIRS > "$OUT/weak150-first3.csv"; head -4 $P/kitchen-20.csv > "$OUT/kitchen-first3.csv"
head -4 $P/holo-22.csv > "$OUT/holo22-first3.csv"

if has check; then
  ev "$Wk/check-chi2-3" $W --pairs "$OUT/weak150-first3.csv" $CHI2
  ev "$Wk/check-simulated-kp-3" $W --pairs "$OUT/weak150-first3.csv" --method simulated
  ev "$K/check-nrf24-bp-gt-3" $KD --pairs "$OUT/kitchen-first3.csv" $KN
  ev "$K/check-sim24-bp-gt-3" $KD --pairs "$OUT/kitchen-first3.csv" --method simulated --option n_select=24 $BP $GT
  { samepose "$Wk/check-chi2-3" "$Wk/s16-chi2-half29"; samepose "$Wk/check-simulated-kp-3" "$Wk/s14-simulated-kp"
    samepose "$K/check-nrf24-bp-gt-3" $S15K/K-nrf24-bp-gt; samepose "$K/check-sim24-bp-gt-3" $S15K/K-sim24-bp-gt
    [[ -f "$H/check-nrf24-bp-gt-3/results.json" ]] && samepose "$H/check-nrf24-bp-gt-3" $S15H/nrf24-bp-gt || true; } > "$OUT/check.txt"
fi
if has chi2; then
  ev "$Wk/nerfels-cov24-bp-chi2-other22" $W --pairs "$OUT/weak150-other22.csv" $CHI2
  [[ -f "$Wk/nerfels-cov24-bp-chi2/results.json" ]] || \
    "$PY" scripts/join_runs.py "$Wk/nerfels-cov24-bp-chi2" "$Wk/s16-chi2-half29" "$Wk/nerfels-cov24-bp-chi2-other22" \
      --pairs $PAIRS --ignore model_path
fi
# in two stages (evp): §3.72's 29 first, then all 51 resume it (plain51, after khyb: cut for time)
has plain && evp "$OUT/weak150-half6.csv" "$Wk/nerfels-cov24" $W $NM $COV24
has plain51 && evp $PAIRS "$Wk/nerfels-cov24" $W $NM $COV24
if has khyb; then
  for ga in "depth reference" "field reference" "depth field"; do
    set -- $ga
    ev "$K/g$1-a$2" $KD --pairs $P/kitchen-20.csv $KN --option geometry=$1 --option appearance=$2
  done
fi
has mlp && ev "$H/check-nrf24-bp-gt-3" $HD --pairs "$OUT/holo22-first3.csv" $HN
# the same from PnP's pose (PNP: photometric only, no --start) on holo-22's rows 2-4, to read whether the
# MLP's small drift from the truth is a walk stopping by its start (§3.52)
sed -n '1p;3,5p' $P/holo-22.csv > "$OUT/holo22-rows2-4.csv"
has mlppnp && ev "$H/mlp-pnp" $HD --pairs "$OUT/holo22-rows2-4.csv" ${HN/--start gt/} --option renderer=mlp
has mlp && ev "$H/mlp" $HD --pairs $P/holo-22.csv $HN --option renderer=mlp

if has report; then
  done_() { local v=""; for r in "$@"; do grep -q '"complete": true' "$r/results.json" 2>/dev/null && v="$v $r"; done; echo $v; }
  cmp_() { nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite "$@" --bootstrap 2000 > /dev/null; }
  # 1. chi2 on the 51: against PnP, against `simulated` (the goal's reference, --line 1), against the twin
  C=$Wk/nerfels-cov24-bp-chi2
  if [[ -n "$(done_ $C)" ]]; then
    cmp_ $(done_ $Wk/s14-simulated-kp $Wk/s16-simulated-cov24-bp $Wk/s16-nerfels-cov24-bp $C $Wk/nerfels-cov24) \
      --baseline $Wk/s14-pnp-solved --out "$OUT/cmp-w-pnp"
    cmp_ $(done_ $Wk/s16-nerfels-bp $Wk/s16-nerfels-cov24-bp $C) --baseline $Wk/s14-simulated-kp --line 1 --out "$OUT/cmp-w-sim"
    cmp_ $(done_ $Wk/s16-nerfels-cov24-bp $C) --baseline $Wk/s16-simulated-cov24-bp --line 1 --out "$OUT/cmp-w-simcov24bp"
    cmp_ $C --baseline $Wk/s16-nerfels-cov24-bp --out "$OUT/cmp-w-chi2-vs-mean"
    # the other 22 alone (what the new half adds)
    cmp_ $Wk/nerfels-cov24-bp-chi2-other22 --baseline $Wk/s14-simulated-kp --line 1 --out "$OUT/cmp-w-sim-other22"
    cmp_ $Wk/nerfels-cov24-bp-chi2-other22 --baseline $Wk/s14-pnp-solved --out "$OUT/cmp-w-pnp-other22"
    "$PY" scripts/nselweak_split.py $Wk/s14-pnp-solved $Wk/s14-simulated-kp $Wk/s16-simulated-cov24-bp $C \
      --cut-run $Wk/s16-nerfels-cov24-bp-gt > "$OUT/split-perpair-chi2.txt"
    "$PY" /work/notes/agree.py $Wk/s14-pnp-solved $C $Wk/s16-nerfels-cov24-bp-gt > "$OUT/agree-chi2.txt"
  fi
  # 2. the plain twin: bp against no bp, both 24 coverage in the defaults
  if [[ -n "$(done_ $Wk/nerfels-cov24)" ]]; then
    # the bp run (and PnP, simulated) on the plain run's own pairs (29, or 51 once plain51 ran)
    for r in s16-nerfels-cov24-bp s14-pnp-solved s14-simulated-kp; do
      on_pairs_of "$Wk/$r/results.json" "$Wk/nerfels-cov24/results.json" "$Wk/plainpairs-$r/results.json"
    done
    cmp_ $Wk/plainpairs-s16-nerfels-cov24-bp --baseline $Wk/nerfels-cov24 --out "$OUT/cmp-w-bp-vs-plain"
    cmp_ $Wk/nerfels-cov24 $Wk/plainpairs-s16-nerfels-cov24-bp --baseline $Wk/plainpairs-s14-pnp-solved --out "$OUT/cmp-w-plain-pnp"
    cmp_ $Wk/nerfels-cov24 $Wk/plainpairs-s16-nerfels-cov24-bp --baseline $Wk/plainpairs-s14-simulated-kp --line 1 \
      --out "$OUT/cmp-w-plain-sim"
    "$PY" /work/notes/agree.py $Wk/s14-pnp-solved $Wk/nerfels-cov24 $Wk/s16-nerfels-cov24-bp > "$OUT/agree-plain.txt"
  fi
  # 3. redkitchen's hybrids: against PnP, the Nerfels (N) and the oracle on their footprint (S@N)
  KH=$(done_ $K/gfield-areference $K/gdepth-afield $K/gdepth-areference)
  if [[ -n "$KH" ]]; then
    cmp_ $S15K/K-nrf24-bp-gt $S15K/K-sim24-bp-gt $KH --baseline $B/K-pnp --out "$OUT/cmp-k-pnp"
    cmp_ $S15K/K-sim24-bp-gt $KH --baseline $S15K/K-nrf24-bp-gt --out "$OUT/cmp-k-n"
    SON=$K/gdepth-areference
    [[ -n "$(done_ $SON)" ]] && cmp_ $S15K/K-nrf24-bp-gt $S15K/K-sim24-bp-gt $(done_ $K/gfield-areference $K/gdepth-afield) \
      --baseline $SON --out "$OUT/cmp-k-son"
    [[ -n "$(done_ $K/gdepth-afield $K/gfield-areference)" ]] && cmp_ $K/gdepth-afield --baseline $K/gfield-areference --out "$OUT/cmp-k-hyb"
    T=(env PYTHONPATH=$PWD "$PY" scripts/render16_table.py)
    runs=(--run $S15K/K-nrf24-bp-gt --run $S15K/K-sim24-bp-gt); for r in $KH; do runs+=(--run "$r"); done
    ag=(--against PnP="$OUT/cmp-k-pnp" --against N="$OUT/cmp-k-n")
    [[ -d "$OUT/cmp-k-son" ]] && ag+=(--against S@N="$OUT/cmp-k-son")
    "${T[@]}" "${runs[@]}" "${ag[@]}" --cpu > "$OUT/table-k.md"
    for r in $KH $S15K/K-sim24-bp-gt $S15K/K-nrf24-bp-gt; do "$PY" /work/notes/agree.py $SON $r | tail -1; done > "$OUT/agree-k.txt" || true
  fi
  # 4. renderer=mlp on holo-22
  if [[ -f $H/mlp/results.json ]]; then   # a cut run too (compare keeps the pairs both runs hold)
    cmp_ $S15H/nrf24-bp-gt $H/mlp --baseline $B/H-pnp --line 0.75 --out "$OUT/cmp-h-pnp"
    cmp_ $H/mlp --baseline $S15H/nrf24-bp-gt --out "$OUT/cmp-h-n"
    cmp_ $H/mlp --baseline $S15H/sim24-bp-gt --out "$OUT/cmp-h-sim"
    "$PY" /work/notes/agree.py $H/mlp $S15H/nrf24-bp-gt > "$OUT/agree-mlp.txt"
  fi
  if [[ -n "$(done_ $H/mlp-pnp)" && -f $H/mlp/results.json ]]; then   # per pair: error, moved from PnP, from its GT end
    "$PY" - $H/mlp-pnp $H/mlp $B/H-pnp $S15H/nrf24-bp-pnp $S15H/nrf24-bp-gt > "$OUT/mlp-pnp-pairs.txt" <<'EOF'
import json, sys
import numpy as np
def load(f): return {(p["ref"], p["query"]): p for p in json.load(open(f + "/results.json"))["pairs"]}
def dist(A, B):  # rotation angle (deg) and camera-centre distance (cm) between two T_query_ref
    A, B = np.asarray(A), np.asarray(B); D = A @ np.linalg.inv(B)
    c = np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)
    return np.degrees(np.arccos(c)), 100 * np.linalg.norm(-A[:3, :3].T @ A[:3, 3] + B[:3, :3].T @ B[:3, 3])
mp, mg, pn, bp, bg = (load(f) for f in sys.argv[1:6])
f = lambda p: f"{p['r_err_deg']:.3f} / {100 * p['t_err_m']:.2f}"
g = lambda a, b: "%.3f / %.2f" % dist(a["T_query_ref"], b["T_query_ref"])
for k, a in mp.items():
    print(f"| {k[0]}->{k[1]} | {f(pn[k])} | {f(a)}; {g(a, pn[k])}; {g(a, mg[k])} | {f(mg[k])} | {f(bp[k])}; {g(bp[k], pn[k])}; {g(bp[k], bg[k])} |")
EOF
  fi
  for r in $Wk/*.time* $K/*.time* $H/*.time*; do [[ -f $r ]] && echo "$r: $(awk -F': ' '/User time|System time/ {s += $2} END {printf "%.1f", s}' $r)"; done \
    > "$OUT/cpu.txt" 2>/dev/null || true
  echo "done: $OUT/cmp-*/table.md, $OUT/*.txt" >&2
fi
