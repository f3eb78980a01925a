#!/usr/bin/env bash
# docs/results.md §3.61 "Does the exact room's drift come from aliased textures?": the demo room's
# layout rendered antialiased (`nerfels synth --supersample 4`: each pixel's colour the mean of
# 4 x 4 rays, depth and normals the centre ray's) beside the point-sampled room it was
# (/work/runs9/demo-room), the same 20 pairs, each room with its own SIFT matches.
#   bash scripts/results_antialias.sh room       # the antialiased room (runs/room-aa), the N=1 bit check
#   bash scripts/results_antialias.sh pairs      # its pairs file: the same 20 pairs as synth-20.csv?
#   bash scripts/results_antialias.sh pnp        # PnP on it (its own match cache runs/aa/sift)
#   bash scripts/results_antialias.sh photo      # simulated / planar, n_select 6 and 24, from the truth, both rooms
#   bash scripts/results_antialias.sh swap       # a cache for the AA room holding the point-sampled room's matches
#   bash scripts/results_antialias.sh ptm        # PnP and the photo runs on the AA room with those matches (same patches)
#   bash scripts/results_antialias.sh residuals  # simulated's per-patch residual at the truth: pt, aa, aa with pt's matches
#   bash scripts/results_antialias.sh nerfels    # the shipped demo model (trained on the point-sampled room): pt, aa, ptm
#   bash scripts/results_antialias.sh diag       # nerfels diagnose at the truth, simulated, pt and aa with pt's matches
#   bash scripts/results_antialias.sh timing     # render_frame CPU ms a frame: main's N=1, this branch's N=1 and N=4
#   bash scripts/results_antialias.sh report     # the comparison tables
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh  # ev OUT ARGS (skipped when complete; nice, one thread, OUT.time), cpu OUT
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
OUT=${OUT:-runs/aa}
mkdir -p "$OUT"
PT=/work/runs9/demo-room                 # point-sampled (supersample 1): the room of §3.41 / §3.55
AA=runs/room-aa                          # the same layout, supersample 4
P20=/work/runs9/pairs/synth-20.csv
PTPNP=/work/runs9/base/R-pnp             # PnP on the point-sampled room: 0.165 deg / 0.98 cm
ROOM_pt=("$PT" --pairs "$P20" --features sift --match-cache /work/cache/demo-room-sift --workers 1 --threads 1 --no-progress)
ROOM_aa=("$AA" --pairs "$P20" --features sift --match-cache "$OUT/sift" --workers 1 --threads 1 --no-progress)
ROOM_ptm=("$AA" --pairs "$P20" --features sift --match-cache "$OUT/sift-ptm" --workers 1 --threads 1 --no-progress)
PHOTO=(--start gt --option preset=noise --option reprojection=false)
sel() { [ "$1" = 6 ] || echo "--option n_select=$1"; }  # 6 is the default: the plain runs of §3.55
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
for step in "$@"; do
  case $step in
    room)
      [ -f "$AA/scene.json" ] || nice -n 10 /usr/bin/time -v -o runs/room-aa.time "$PY" -m nerfels.cli synth "$AA" \
        --seed 0 --frames 60 --width 320 --height 240 --supersample 4 --workers 1 --quiet
      echo "room-aa: $(cpu runs/room-aa) CPU s"
      # supersample 1 on this branch: every frame file identical to the room main wrote
      [ -f runs/room-n1/scene.json ] || nice -n 10 /usr/bin/time -v -o runs/room-n1.time "$PY" -m nerfels.cli synth runs/room-n1 \
        --seed 0 --frames 60 --width 320 --height 240 --workers 1 --quiet
      echo "room-n1: $(cpu runs/room-n1) CPU s"
      n=0; for f in "$PT"/frame-*; do cmp -s "$f" "runs/room-n1/$(basename "$f")" || { echo "differs: $f"; n=$((n + 1)); }; done
      echo "supersample 1 against $PT: $n of $(ls "$PT"/frame-* | wc -l) frame files differ" ;;
    pairs)
      [ -f "$OUT/pairs-aa.csv" ] || nice -n 10 "$PY" -m nerfels.cli pairs "$AA" --stride 1 --max-pairs 100 --seed 0 --out "$OUT/pairs-aa.csv"
      head -21 "$OUT/pairs-aa.csv" > "$OUT/pairs-aa-20.csv"
      cmp "$OUT/pairs-aa-20.csv" "$P20" && echo "the first 20 pairs of the antialiased room are synth-20.csv, byte for byte" ;;
    pnp)
      ev "$OUT/aa-pnp" "${ROOM_aa[@]}" --method pnp; echo "aa-pnp $(cpu "$OUT/aa-pnp") CPU s" ;;
    photo)
      for n in 6 24; do for m in simulated planar; do for r in pt aa; do
        v=ROOM_$r[@]; ev "$OUT/$r-$m-$n" "${!v}" --method $m "${PHOTO[@]}" $(sel $n)
        echo "$r-$m-$n $(cpu "$OUT/$r-$m-$n") CPU s"
      done; done; done ;;
    swap)
      nice -n 10 "$PY" scripts/antialias_swap.py "$P20" --from "$PT" --from-cache /work/cache/demo-room-sift \
        --to "$AA" --out "$OUT/sift-ptm" | tail -1 ;;
    ptm)
      ev "$OUT/ptm-pnp" "${ROOM_ptm[@]}" --method pnp
      for n in 6 24; do for m in simulated planar; do
        ev "$OUT/ptm-$m-$n" "${ROOM_ptm[@]}" --method $m "${PHOTO[@]}" $(sel $n); echo "ptm-$m-$n $(cpu "$OUT/ptm-$m-$n") CPU s"
      done; done ;;
    residuals)
      for r in pt aa ptm; do
        d=$PT; mc=/work/cache/demo-room-sift; [ $r = aa ] && { d=$AA; mc=$OUT/sift; }; [ $r = ptm ] && { d=$AA; mc=$OUT/sift-ptm; }
        [ -f "$OUT/res-$r.json" ] || nice -n 10 "$PY" scripts/oraclegap.py residuals "$d" "$P20" --max-pairs ${RES_PAIRS:-20} \
          --match-cache "$mc" --out "$OUT/res-$r.json" > "$OUT/res-$r.log"
        echo "== residuals $r"; "$PY" scripts/oraclegap.py report "$OUT/res-$r.json"
      done ;;
    nerfels)  # the shipped model was trained on the point-sampled room; a private inversion cache for the AA room
      for n in 6 24; do
        ev "$OUT/aa-nerfels-$n" "${ROOM_aa[@]}" --method nerfels --model assets/demo/model.pt --inversion-cache "$OUT/inv" \
          "${PHOTO[@]}" $(sel $n)
        echo "aa-nerfels-$n $(cpu "$OUT/aa-nerfels-$n") CPU s"
        # the point-sampled room's runs of §3.44 / §3.56 (their saved runs are gone): rerun here
        ev "$OUT/pt-nerfels-$n" "${ROOM_pt[@]}" --method nerfels --model assets/demo/model.pt --inversion-cache /work/cache/inv-room \
          "${PHOTO[@]}" $(sel $n)
        echo "pt-nerfels-$n $(cpu "$OUT/pt-nerfels-$n") CPU s"
      done
      # the AA room's images with the point-sampled room's matches (the same Nerfels selected)
      for n in ${PTM_NERFELS:-6 24}; do
        ev "$OUT/ptm-nerfels-$n" "${ROOM_ptm[@]}" --method nerfels --model assets/demo/model.pt --inversion-cache "$OUT/inv" \
          "${PHOTO[@]}" $(sel $n)
        echo "ptm-nerfels-$n $(cpu "$OUT/ptm-nerfels-$n") CPU s"
      done ;;
    diag)  # the photometric term's residual scale, information and first-order shift at the truth, per pair
      for r in pt ptm; do
        d=$PT; mc=/work/cache/demo-room-sift; [ $r = ptm ] && { d=$AA; mc=$OUT/sift-ptm; }; mkdir -p "$OUT/diag-$r"
        tail -n +2 "$P20" | head -${DIAG_PAIRS:-20} | while IFS=, read -r ref query _; do
          o=$OUT/diag-$r/${ref}_${query}; [ -f "$o/diagnosis.json" ] && continue
          nice -n 10 "$PY" -m nerfels.cli diagnose "$d" --ref "$ref" --query "$query" --method simulated --start gt \
            --option preset=noise --option reprojection=false --match-cache "$mc" --slice-n 3 --threads 1 --out "$o" > "$o.log" 2>&1
        done
      done
      "$PY" scripts/antialias_report.py diag pt="$OUT/diag-pt" ptm="$OUT/diag-ptm" ;;
    report)  # `nerfels compare` within each room, against that room's PnP
      cmp_runs() {  # cmp_runs BASELINE OUT PREFIX: every PREFIX-* photometric run that exists
        local a=(); for r in simulated-6 simulated-24 planar-6 planar-24 nerfels-6 nerfels-24; do
          [ -f "$OUT/$3-$r/results.json" ] && a+=("$OUT/$3-$r"); done
        "${N[@]}" "${a[@]}" --baseline "$1" --out "$2" > /dev/null
      }
      cmp_runs "$PTPNP" "$OUT/cmp-ptpnp" pt
      cmp_runs "$OUT/aa-pnp" "$OUT/cmp-aapnp" aa
      cmp_runs "$OUT/ptm-pnp" "$OUT/cmp-ptmpnp" ptm
      for c in "$OUT"/cmp-*; do echo "== $c"; sed -n '/^| run |  | pairs/,$p' "$c/table.md" | grep -E '^\| |Holm'; done
      # across the two rooms (compare refuses two datasets; their poses are one truth): pair by pair
      R=(env PYTHONPATH=$PWD "$PY" scripts/antialias_report.py)
      "${R[@]}" pairs "$PTPNP" "$OUT/ptm-pnp" "$OUT/aa-pnp"
      for m in simulated-6 simulated-24 planar-6 planar-24 nerfels-6 nerfels-24; do
        [ -f "$OUT/pt-$m/results.json" ] && "${R[@]}" pairs "$OUT/pt-$m" $(for r in ptm aa; do [ -f "$OUT/$r-$m/results.json" ] && echo "$OUT/$r-$m"; done)
      done
      "${R[@]}" pt="$OUT/res-pt.json:$OUT/pt-simulated-6" ptm="$OUT/res-ptm.json:$OUT/ptm-simulated-6" aa="$OUT/res-aa.json:$OUT/aa-simulated-6"
      for f in "$OUT"/*.time; do echo "$(basename "$f" .time) $(cpu "${f%.time}") CPU s"; done ;;
    timing)  # 20 frames of the 320 x 240 room each; MAIN is main's checkout (default /work/main)
      t='import sys, time
from nerfels.data.synth import SynthConfig, build_room, render_frame, room_trajectory
cfg = SynthConfig(frames=60, width=320, height=240); scene = build_room(cfg); poses, _ = room_trajectory(scene, cfg)
render_frame(scene, cfg.K, poses[0], 320, 240); kw = {"supersample": int(sys.argv[1])} if len(sys.argv) > 1 else {}
t0 = time.process_time()
for i in range(0, 60, 3): render_frame(scene, cfg.K, poses[i], 320, 240, **kw)
print(f"{(time.process_time() - t0) / 20 * 1000:.1f} ms CPU a frame")'
      for k in 1 2 3; do
        echo "main N=1: $(PYTHONPATH=${MAIN:-/work/main} nice -n 10 "$PY" -c "$t")"
        echo "branch N=1: $(nice -n 10 "$PY" -c "$t" 1)"
      done
      echo "branch N=4: $(nice -n 10 "$PY" -c "$t" 4)" ;;
    *) echo "unknown step $step" >&2; exit 2 ;;
  esac
done
