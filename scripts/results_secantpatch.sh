#!/usr/bin/env bash
# Reproduces docs/results.md §3.48 (session 12): the raw-pixel patches (`planar`, `simulated`)
# photometric only from the truth under a secant LM schedule (`--option lm_fd_schedule=0.004,0.001`;
# its stages differenced the patch model's pixels and colours up to main 5e4ec64, the cost's residuals
# (`lm_jacobian=secant`) since 89ee67e: part 1's planar-secant run is the former, part 1b's the latter),
# beside the plain runs, and issue 20's goal 4 (the weak-keypoint regime) judged pair by pair.
#   OUT (runs/s12): where the runs and the comparisons go;  B (/work/runs9/base): the shared PnP runs;
#   PLAIN (/work/runs11-saved/paired/s11): §3.43's plain photometric-only runs from the truth;
#   INV: a private copy of /work/cache/inv-hololens-weak (an inversion cache is written to).
# Every eval: --workers 1 --threads 1 under nice -n 10; a finished run (complete) is kept.
# Usage: bash scripts/results_secantpatch.sh            (from the repository root)
set -euo pipefail
OUT=${OUT:-runs/s12}; B=${B:-/work/runs9/base}; P=${P:-/work/runs9/pairs}
PLAIN=${PLAIN:-/work/runs11-saved/paired/s11}; INV=${INV:-$OUT/inv-hololens-weak}
N=${NERFELS:-nerfels}
mkdir -p "$OUT/weak" "$OUT/weak150" "$OUT/room" "$OUT/h"
[ -d "$INV" ] || cp -r /work/cache/inv-hololens-weak "$INV"
ev() { local out=$1; shift; if grep -q '"complete": true' "$out/results.json" 2>/dev/null; then return; fi
  echo "== $(date +%T) $out" >&2
  /usr/bin/time -f "%U user %S sys %e wall" -o "$out.time" nice -n 10 $N eval "$@" --out "$out" > "$out.log" 2>&1; }
compare() { nice -n 10 $N compare --overwrite "$@" --bootstrap 2000 > /dev/null; }
SEC="--option lm_fd_schedule=0.004,0.001"
G="--start gt --option preset=noise --option reprojection=false"

# part 1: holo-22, photometric only from the truth, with the secant schedule (the plain runs are $PLAIN/H-*-gt-here)
H="../shared/data/hololens-000 --pairs $P/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
for m in planar simulated; do ev $OUT/H-$m-gt-sec $H --method $m $G $SEC; done
ev $OUT/H-planar-gt-plain $H --method planar $G          # main's plain path re-run: bit-identical to $PLAIN's
ln -sfn "$B/H-pnp" $OUT/h/pnp
for m in planar simulated; do ln -sfn "$PLAIN/H-$m-gt-here" $OUT/h/$m-plain; ln -sfn "../H-$m-gt-sec" $OUT/h/$m-secant; done
compare $OUT/h/pnp $OUT/h/{planar,simulated}-{plain,secant} --baseline $OUT/h/pnp --line 0.75 --out $OUT/cmp-H-g1
for m in planar simulated; do compare $OUT/h/$m-plain $OUT/h/$m-secant --baseline $OUT/h/$m-plain --out $OUT/cmp-H-$m-sec-vs-plain; done
# part 1b: planar under the residuals' secant (main 89ee67e's lm_jacobian=secant: the query sampled at the moved
# pixels differenced too; the schedule's stages use it since then, so on main today part 1's H-planar-gt-sec is this too)
ev $OUT/H-planar-gt-rsec $H --method planar $G $SEC
RS="--option lm_jacobian=secant --option lm_fd_step=0.001"
ev $OUT/H-planar-gt-rsec-only $H --method planar $G $RS                   # the whole solve a 1 mm secant of the residuals
ev $OUT/H-planar-gt-rsec-only-it200 $H --method planar $G $RS --option iters=200
ln -sfn ../H-planar-gt-rsec $OUT/h/planar-rsecant; ln -sfn ../H-planar-gt-rsec-only $OUT/h/planar-rsecant-only
ln -sfn ../H-planar-gt-rsec-only-it200 $OUT/h/planar-rsecant-only-it200
compare $OUT/h/pnp $OUT/h/planar-{plain,rsecant,rsecant-only} --baseline $OUT/h/pnp --line 0.75 --out $OUT/cmp-H-planar-rsec
compare $OUT/h/planar-plain $OUT/h/planar-{rsecant,rsecant-only} --baseline $OUT/h/planar-plain --out $OUT/cmp-H-planar-rsec-vs-plain
compare $OUT/h/pnp $OUT/h/planar-rsecant-only-it200 --baseline $OUT/h/pnp --line 0.75 --out $OUT/cmp-H-planar-rsec-it200
compare $OUT/h/planar-plain $OUT/h/planar-rsecant-only-it200 --baseline $OUT/h/planar-plain --out $OUT/cmp-H-planar-rsec-it200-vs-plain
compare $OUT/h/planar-rsecant-only $OUT/h/planar-rsecant-only-it200 --baseline $OUT/h/planar-rsecant-only --out $OUT/cmp-H-planar-rsec-it200-vs-it50

# part 1b: the demo room, `gt` matches, on the 7 pairs of synth-20 that PnP solves ($B/S-pnp)
python - "$B/S-pnp/results.json" "$P/synth-20.csv" "$OUT/synth-7.csv" <<'PY'
import csv, json, sys
ok = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"}
rows = list(csv.DictReader(open(sys.argv[2])))
with open(sys.argv[3], "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0])); w.writeheader(); w.writerows(r for r in rows if (r["ref"], r["query"]) in ok)
PY
S7="/work/runs9/demo-room --pairs $OUT/synth-7.csv --features gt --keypoint-noise 8 --workers 1 --threads 1 --no-progress"
ev $OUT/room/S-pnp $S7 --method pnp
ev $OUT/room/S-simulated-gt-plain $S7 --method simulated $G
ev $OUT/room/S-simulated-gt-sec $S7 --method simulated $G $SEC
compare $OUT/room/S-pnp $OUT/room/S-simulated-gt-{plain,sec} --baseline $OUT/room/S-pnp --line 0.75 --out $OUT/cmp-S-g1
compare $OUT/room/S-simulated-gt-plain $OUT/room/S-simulated-gt-sec --baseline $OUT/room/S-simulated-gt-plain --out $OUT/cmp-S-sec-vs-plain
ev $OUT/room/S-simulated-gt-it200 $S7 --method simulated $G --option iters=200     # is the 50-iteration cap what places the plain solve?
compare $OUT/room/S-simulated-gt-{plain,it200} --baseline $OUT/room/S-simulated-gt-plain --out $OUT/cmp-S-it200-vs-plain

# part 2: goal 4, the weak-keypoint regime (§3.7, §3.23, §3.33), pair by pair
W="../shared/data/hololens-000 --features sift --option features_resize_max=135 --option features_max_keypoints=64 --match-cache /work/cache/hololens-000-sift-weak --workers 1 --threads 1 --no-progress"
NM="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache $INV --option strategy=coverage --option n_select=12 --option photo_weight=chi2"
ev $OUT/weak/pnp $W --pairs $P/holo-150-first60.csv --method pnp
python - "$OUT/weak/pnp/results.json" "$P/holo-150-first60.csv" "$OUT/weak-solved.csv" <<'PY'
import csv, json, sys
ok = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"}
rows = list(csv.DictReader(open(sys.argv[2])))
with open(sys.argv[3], "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0])); w.writeheader(); w.writerows(r for r in rows if (r["ref"], r["query"]) in ok)
PY
S="--pairs $OUT/weak-solved.csv"
ev $OUT/weak/pnp-solved $W $S --method pnp               # the 23 solves again: the same poses, the baseline of every comparison
ev $OUT/weak/simulated-kp $W $S --method simulated
ev $OUT/weak/nerfels-cov-n12-chi2 $W $S $NM
ev $OUT/weak/nerfels-cov-n12-chi2-sec $W $S $NM $SEC
Wk=$OUT/weak
compare $Wk/pnp-solved $Wk/simulated-kp $Wk/nerfels-cov-n12-chi2{,-sec} --baseline $Wk/pnp-solved --out $OUT/cmp-weak-pnp
compare $Wk/simulated-kp $Wk/nerfels-cov-n12-chi2{,-sec} --baseline $Wk/simulated-kp --line 1 --out $OUT/cmp-weak-sim
compare $Wk/nerfels-cov-n12-chi2{,-sec} --baseline $Wk/nerfels-cov-n12-chi2 --out $OUT/cmp-weak-sec-vs-plain
# part 2b: the same on all 150 pairs of the file whose first 60 are holo-150-first60 (PnP's solves; no secant run)
ev $OUT/weak150/pnp $W --pairs $P/holo-150.csv --method pnp
python - "$OUT/weak150/pnp/results.json" "$P/holo-150.csv" "$OUT/weak150-solved.csv" <<'PY'
import csv, json, sys
ok = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"}
rows = list(csv.DictReader(open(sys.argv[2])))
with open(sys.argv[3], "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0])); w.writeheader(); w.writerows(r for r in rows if (r["ref"], r["query"]) in ok)
PY
S="--pairs $OUT/weak150-solved.csv"; Wk=$OUT/weak150
ev $Wk/pnp-solved $W $S --method pnp
ev $Wk/simulated-kp $W $S --method simulated
ev $Wk/nerfels-cov-n12-chi2 $W $S $NM
compare $Wk/pnp-solved $Wk/simulated-kp $Wk/nerfels-cov-n12-chi2 --baseline $Wk/pnp-solved --out $OUT/cmp-weak150-pnp
compare $Wk/simulated-kp $Wk/nerfels-cov-n12-chi2 --baseline $Wk/simulated-kp --line 1 --out $OUT/cmp-weak150-sim
echo "done: $OUT/cmp-*/table.md" >&2
