#!/usr/bin/env bash
# docs/results.md §3.66: a per-frame focal length for HoloLens (session 15).  §3.38's dense set (the
# first 40 frames, each with the next 1-6: 149 pairs, 148 solved) rebuilt with the published commands;
# the rigid per-frame correction held out over five folds against the same solve with each frame's
# focal length freed (one scale on fx and fy, or fx and fy apart; a 1% prior); the fitted scales
# against the frames' scene depth and time; the held-out residual by frame gap, row, radius, depth;
# then §3.39's graph reference for holo-22's frames rebuilt from SIFT edges, rigid and with the focal
# term, certified on holo-22's own SIFT matches, and goal 1's photometric-only runs started at it.
#   bash scripts/results_pframe.sh                  # PARTS="data frames analysis room ref goal1 report"
#   PARTS=report bash scripts/results_pframe.sh     # the tables from the finished runs
# Every step `nice -n 10`, one thread; the CPU seconds of each run in OUT/*.time.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/s15}; PG=${PG:-runs/pgt}; SHARE=${SHARE:-/work/runs15/ref}
mkdir -p "$OUT" "$PG"
P=(nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD "$PY")
T() { local t=$1; shift; /usr/bin/time -v -o "$t" "$@"; }
HOLO=../shared/data/hololens-000; SIFT=/work/cache/hololens-000-sift; B=/work/runs9/base
H=("$HOLO" --pairs /work/runs9/pairs/holo-22.csv --features sift --match-cache "$SIFT" --workers 1 --threads 1 --no-progress)
NERF=(--model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens)
PHOTO=(--option preset=noise --option reprojection=false)
for part in ${PARTS:-data frames analysis room ref goal1 report}; do case $part in
data)
  "${P[@]}" scripts/dense_pairs.py "$HOLO" "$OUT/holo-dense40.csv" --frames 40              # 149 pairs over 40 frames
  T "$OUT/Hd-collect.time" "${P[@]}" scripts/gt_floor.py collect "$HOLO" "$OUT/holo-dense40.csv" "$OUT/Hd-data.npz" \
    --match-cache "$SIFT" > "$OUT/Hd-collect.log" 2>&1 ;;                                     # 148 solved
frames)
  # the rigid correction on main's code (§3.38's row: 29.7 / 112 of 148 since session 11), then beside it
  # the focal models; the rigid rows of the second run equal the first's pair for pair
  T "$OUT/Hd-focal.time" "${P[@]}" scripts/gt_calibrate.py frames "$OUT/Hd-data.npz" --frame-focal scale,xy \
    --prior-focal 0.01 --json "$OUT/Hd-focal.json" > "$OUT/Hd-focal.log" 2>&1 ;;
analysis)
  "${P[@]}" scripts/pframe_analysis.py scales "$OUT/Hd-data.npz" "$OUT/Hd-focal.json" "$HOLO" --json "$OUT/Hd-scales.json"
  "${P[@]}" scripts/pframe_analysis.py residuals "$OUT/Hd-data.npz" "$OUT/Hd-focal.json" --json "$OUT/Hd-resid.json" \
    > "$OUT/Hd-resid.log" ;;
room)
  # the control: the exact demo room's dense set (§3.38's), one fold, the same models and analysis
  "${P[@]}" scripts/dense_pairs.py /work/runs9/demo-room "$OUT/synth-dense40.csv" --frames 40              # 219 pairs
  T "$OUT/Sd-collect.time" "${P[@]}" scripts/gt_floor.py collect /work/runs9/demo-room "$OUT/synth-dense40.csv" \
    "$OUT/Sd-data.npz" --features gt --keypoint-noise 0.5 > "$OUT/Sd-collect.log" 2>&1
  T "$OUT/Sd-focal.time" "${P[@]}" scripts/gt_calibrate.py frames "$OUT/Sd-data.npz" --frame-focal scale,xy --max-folds 1 \
    --no-halves --json "$OUT/Sd-focal.json" > "$OUT/Sd-focal.log" 2>&1
  "${P[@]}" scripts/pframe_analysis.py residuals "$OUT/Sd-data.npz" "$OUT/Sd-focal.json" --json "$OUT/Sd-resid.json" \
    > "$OUT/Sd-resid.log" ;;
ref)
  T "$PG/H22-collect.time" "${P[@]}" scripts/gt_floor.py collect "$HOLO" /work/runs9/pairs/holo-22.csv "$PG/H22-data.npz" \
    --match-cache "$SIFT" > "$PG/H22-collect.log" 2>&1
  "${P[@]}" scripts/pseudo_gt.py graph "$PG/H22-data.npz" /work/runs9/pairs/holo-22.csv "$PG/H-edges.csv"   # 168 edges, 76 frames
  T "$PG/H-edges-collect.time" "${P[@]}" scripts/gt_floor.py collect "$HOLO" "$PG/H-edges.csv" "$PG/H-edges.npz" \
    --match-cache "$SIFT" > "$PG/H-edges-collect.log" 2>&1                                    # SIFT (§3.39: ALIKED)
  for v in "" -xy; do
    f=(); [ -n "$v" ] && f=(--focal xy --sigma-focal 0.01)
    T "$PG/H-ref$v.time" "${P[@]}" scripts/pseudo_gt.py solve "$PG/H-edges.npz" "$PG/H-ref$v.npz" --edge-floor --max-iter 300 \
      "${f[@]}" > "$PG/H-ref$v.log" 2>&1
    "${P[@]}" scripts/pseudo_gt.py certify "$PG/H22-data.npz" "$PG/H-ref$v.npz" --json "$PG/H-cert$v.json" > "$PG/H-cert$v.log" 2>&1
    "${P[@]}" scripts/pseudo_gt.py poses "$PG/H22-data.npz" "$PG/H-ref$v.npz" "$PG/H-ref$v-poses.json"
  done
  mkdir -p "$SHARE"; cp "$PG/H-ref-poses.json" "$SHARE/H22-ref-poses.json" ;;                # the rigid reference (bstH reads it)
goal1)
  S=(--start "$PG/H-ref-poses.json")
  ev "$OUT/g1/nerfels6-ref"   "${H[@]}" "${S[@]}" --method nerfels "${NERF[@]}" "${PHOTO[@]}"
  ev "$OUT/g1/nerfels24-ref"  "${H[@]}" "${S[@]}" --method nerfels "${NERF[@]}" "${PHOTO[@]}" --option n_select=24
  ev "$OUT/g1/simulated24-ref" "${H[@]}" "${S[@]}" --method simulated "${PHOTO[@]}" --option n_select=24
  ev "$OUT/g1/direct-ref"     "${H[@]}" "${S[@]}" --method direct --option reprojection=false ;;
report)
  sed -n '/^| truth |/,/^(fold 0 in-sample, rotation+translation+focal xy/p' "$OUT/Hd-focal.log"
  grep -E "even pairs against odd" "$OUT/Hd-focal.log"
  "${P[@]}" scripts/pframe_analysis.py compare "$OUT/Hd-focal.json"; "${P[@]}" scripts/pframe_analysis.py compare "$OUT/Sd-focal.json"
  "${P[@]}" scripts/pframe_analysis.py scales "$OUT/Hd-data.npz" "$OUT/Hd-focal.json" "$HOLO" | sed -n '/^| model/,$p'
  cat "$OUT/Hd-resid.log"
  sed -n '/^| truth |/,/^$/p' "$OUT/Sd-focal.log"; grep -E "^(none|rotation)|^\| [0-9] \|" "$OUT/Sd-resid.log"
  for v in "" -xy; do grep -E "edges,|median \|Sampson\| over|per edge|corrections:|focal scales" "$PG/H-ref$v.log"
    sed -n '/^| pose |/,$p' "$PG/H-cert$v.log"; done
  R=(); for r in nerfels6 nerfels24 simulated24 direct; do
    [ -f "$OUT/g1/$r-ref/results.json" ] && R+=(--run "$r=$OUT/g1/$r-ref/results.json"); done
  "${P[@]}" scripts/reference_drift.py "$PG/H-ref-poses.json" --run pnp=$B/H-pnp/results.json "${R[@]}"
  for r in nerfels6 nerfels24 simulated24 direct; do [ -f "$OUT/g1/$r-ref.time" ] && echo "$r: $(cpu "$OUT/g1/$r-ref") CPU s"; done ;;
*) echo "unknown part $part" >&2; exit 2 ;;
esac; done
