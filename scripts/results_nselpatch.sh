#!/usr/bin/env bash
# docs/results.md §3.60: more patches (n_select=24, 48; the paper's and the default's 6) for the oracle
# (`simulated`), `planar` and `nerfels` on HoloLens holo-22, redkitchen kitchen-20 and the demo room
# (and the 16 x 12 grid, `grid=16x12`, where the 8 x 6 grid's cells cap the count),
# photometric only from the truth (the drift), and the defaults from PnP against PnP
# (/work/runs9/base/{H,K,R}-pnp).  SIFT, the shared match and inversion caches.
#   bash scripts/results_nselpatch.sh [runs] [report]      (both when no argument; runs resume)
# OUT (default runs/np14) holds the runs; STAGES (default all) picks run groups: holo kitchen room extra.
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/np14}
STAGES=${STAGES:-"holo kitchen room extra"}
WHAT=${*:-runs report}
mkdir -p "$OUT"
D=../shared/data; P=/work/runs9/pairs; B=/work/runs9/base
C=(--workers 1 --threads 1 --no-progress --features sift)
HOLO=("$D/hololens-000" --pairs "$P/holo-22.csv" --match-cache /work/cache/hololens-000-sift "${C[@]}")
KIT=("$D/7scenes-redkitchen" --pairs "$P/kitchen-20.csv" --match-cache /work/cache/7scenes-redkitchen-sift "${C[@]}")
ROOM=(/work/runs9/demo-room --pairs "$P/synth-20.csv" --match-cache /work/cache/demo-room-sift "${C[@]}")
KNRF=(--method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache /work/cache/inv-kitchen)
RNRF=(--method nerfels --model assets/demo/model.pt --inversion-cache /work/cache/inv-room)
GT=(--start gt --option preset=noise --option reprojection=false)
has() { [[ " $STAGES " == *" $1 "* ]]; }

if [[ " $WHAT " == *" runs "* ]]; then
  # in the order they were run (the cheap ones first where a group had to wait)
  ! has holo    || ev "$OUT/H-sim6-gt"   "${HOLO[@]}" --method simulated "${GT[@]}"
  ! has holo    || ev "$OUT/H-sim24-gt"  "${HOLO[@]}" --method simulated "${GT[@]}" --option n_select=24
  ! has holo    || ev "$OUT/H-pl6-gt"    "${HOLO[@]}" --method planar "${GT[@]}"
  ! has holo    || ev "$OUT/H-pl24-gt"   "${HOLO[@]}" --method planar "${GT[@]}" --option n_select=24
  ! has kitchen || ev "$OUT/K-nrf24-def" "${KIT[@]}" "${KNRF[@]}" --option n_select=24
  ! has kitchen || ev "$OUT/K-nrf6-def"  "${KIT[@]}" "${KNRF[@]}"
  ! has kitchen || ev "$OUT/K-sim6-def"  "${KIT[@]}" --method simulated
  ! has kitchen || ev "$OUT/K-sim24-def" "${KIT[@]}" --method simulated --option n_select=24
  ! has kitchen || ev "$OUT/K-sim6-gt"   "${KIT[@]}" --method simulated "${GT[@]}"
  ! has kitchen || ev "$OUT/K-sim24-gt"  "${KIT[@]}" --method simulated "${GT[@]}" --option n_select=24
  ! has kitchen || ev "$OUT/K-nrf6-gt"   "${KIT[@]}" "${KNRF[@]}" "${GT[@]}"
  # the 8 x 6 grid's cells holding a PnP inlier cap the count: a 16 x 12 grid lets 24 be reached
  ! has extra   || ev "$OUT/H-sim24g-gt" "${HOLO[@]}" --method simulated "${GT[@]}" --option n_select=24 --option grid=16x12
  ! has extra   || ev "$OUT/H-pl24g-gt"  "${HOLO[@]}" --method planar "${GT[@]}" --option n_select=24 --option grid=16x12
  ! has room    || ev "$OUT/R-nrf24-def" "${ROOM[@]}" "${RNRF[@]}" --option n_select=24
  ! has room    || ev "$OUT/R-nrf6-def"  "${ROOM[@]}" "${RNRF[@]}"
  # the defaults of the oracle and planar on HoloLens and of the oracle on the room
  ! has extra   || ev "$OUT/H-sim6-def"  "${HOLO[@]}" --method simulated
  ! has extra   || ev "$OUT/H-sim24-def" "${HOLO[@]}" --method simulated --option n_select=24
  ! has extra   || ev "$OUT/H-pl6-def"   "${HOLO[@]}" --method planar
  ! has extra   || ev "$OUT/H-pl24-def"  "${HOLO[@]}" --method planar --option n_select=24
  ! has extra   || ev "$OUT/R-sim6-def"  "${ROOM[@]}" --method simulated
  ! has extra   || ev "$OUT/R-sim24-def" "${ROOM[@]}" --method simulated --option n_select=24
  ! has kitchen || ev "$OUT/K-nrf24-gt"  "${KIT[@]}" "${KNRF[@]}" "${GT[@]}" --option n_select=24
  # the room from the truth: 48, and §3.56's 6 and 24 (their saved runs are gone: rerun)
  ! has room    || ev "$OUT/R-nrf48-gt"  "${ROOM[@]}" "${RNRF[@]}" "${GT[@]}" --option n_select=48
  ! has room    || ev "$OUT/R-nrf24-gt"  "${ROOM[@]}" "${RNRF[@]}" "${GT[@]}" --option n_select=24
  ! has room    || ev "$OUT/R-nrf6-gt"   "${ROOM[@]}" "${RNRF[@]}" "${GT[@]}"
  ! has extra   || ev "$OUT/H-sim48-gt"  "${HOLO[@]}" --method simulated "${GT[@]}" --option n_select=48
  # 48 on the 8 x 6 grid holds at most one patch a cell (48 cells): 48 on a 16 x 12 grid
  ! has room    || ev "$OUT/R-nrf48g-gt" "${ROOM[@]}" "${RNRF[@]}" "${GT[@]}" --option n_select=48 --option grid=16x12
  ! has extra   || ev "$OUT/H-sim48g-gt" "${HOLO[@]}" --method simulated "${GT[@]}" --option n_select=48 --option grid=16x12
  # is it the finer grid or the count: 24 on the 16 x 12 grid
  ! has room    || ev "$OUT/R-nrf24g-gt" "${ROOM[@]}" "${RNRF[@]}" "${GT[@]}" --option n_select=24 --option grid=16x12
fi

if [[ " $WHAT " == *" report "* ]]; then
  N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
  done_run() { grep -q '"complete": true' "$1/results.json" 2>/dev/null; }
  # cmp NAME BASELINE RUN...: the runs that exist, judged pair by pair against BASELINE
  cmp() {
    local name=$1 base=$2; shift 2; local runs=()
    for r in "$@"; do done_run "$r" && runs+=("$r"); done
    done_run "$base" && [ ${#runs[@]} -gt 0 ] || return 0
    "${N[@]}" "${runs[@]}" --baseline "$base" --out "$OUT/$name" > /dev/null
    echo "== $name (baseline $base)"; sed -n '/^| run |  | pairs/,$p' "$OUT/$name/table.md" | grep -E '^\| |Holm'
  }
  cmp cmp-H-pnp "$B/H-pnp" "$OUT"/H-{sim6,sim24,sim48,sim24g,sim48g,pl6,pl24,pl24g}-gt
  cmp cmp-H-sim "$OUT/H-sim6-gt" "$OUT"/H-{sim24,sim48,sim24g,sim48g}-gt
  cmp cmp-H-pl  "$OUT/H-pl6-gt" "$OUT"/H-{pl24,pl24g}-gt
  cmp cmp-K-pnp "$B/K-pnp" "$OUT"/K-{sim6,sim24,nrf6,nrf24}-gt "$OUT"/K-{sim6,sim24,nrf6,nrf24}-def
  cmp cmp-K-sim "$OUT/K-sim6-gt" "$OUT/K-sim24-gt"
  cmp cmp-K-nrf "$OUT/K-nrf6-gt" "$OUT/K-nrf24-gt"
  cmp cmp-K-simdef "$OUT/K-sim6-def" "$OUT/K-sim24-def"
  cmp cmp-K-nrfdef "$OUT/K-nrf6-def" "$OUT/K-nrf24-def"
  cmp cmp-H-def "$B/H-pnp" "$OUT"/H-{sim6,sim24,pl6,pl24}-def
  cmp cmp-H-simdef "$OUT/H-sim6-def" "$OUT/H-sim24-def"
  cmp cmp-H-pldef "$OUT/H-pl6-def" "$OUT/H-pl24-def"
  cmp cmp-R-pnp "$B/R-pnp" "$OUT"/R-{nrf6,nrf24,nrf48,nrf24g,nrf48g}-gt "$OUT"/R-{nrf6,nrf24,sim6,sim24}-def
  cmp cmp-R-nrf "$OUT/R-nrf6-gt" "$OUT"/R-{nrf24,nrf48,nrf24g,nrf48g}-gt
  cmp cmp-R-nrf48 "$OUT/R-nrf24-gt" "$OUT"/R-{nrf48,nrf24g,nrf48g}-gt
  cmp cmp-R-nrfdef "$OUT/R-nrf6-def" "$OUT/R-nrf24-def"
  cmp cmp-R-simdef "$OUT/R-sim6-def" "$OUT/R-sim24-def"
  # per run: CPU s a pair, and the patches a pair got (median, range): the grid caps n_select
  for t in "$OUT"/*.time; do r=${t%.time}; done_run "$r" || continue
    "$PY" - "$r/results.json" "$(cpu "$r")" <<'PYEOF'
import json, sys
import numpy as np
d = json.load(open(sys.argv[1])); pairs = d["pairs"]
n = [p["extras"]["n_selected"] for p in pairs if "n_selected" in (p.get("extras") or {})]
name = sys.argv[1].split("/")[-2]
sel = f"patches median {np.median(n):g} ({min(n)}-{max(n)})" if n else "no patches recorded"
print(f"{name}: {float(sys.argv[2]) / len(pairs):.1f} CPU s a pair over {len(pairs)} pairs; {sel}")
PYEOF
  done
fi
