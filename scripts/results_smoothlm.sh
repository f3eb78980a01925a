#!/usr/bin/env bash
# docs/results.md §3.50: a secant LM that accepts its steps on the smoothed cost
# (`--option lm_accept=smoothed`: the cost averaged over the secant's 12-pose stencil) on the exact
# demo room, SIFT, photometric only, beside §3.46's exact-acceptance runs
# (/work/runs12-saved/secantroom/sec/{bc-s4c1,s4c1}-{gt,pnp}).
# Usage: bash scripts/results_smoothlm.sh [VARIANT ...]   (PAIRS=... for a subset; OUT=... its folder)
#   e.g. PAIRS=runs/sm/synth-8.csv OUT=runs/sm8 bash scripts/results_smoothlm.sh bc-pnp
set -euo pipefail
PY=${PY:-/work/main/.venv/bin/python}
ROOM=/work/runs9/demo-room
PAIRS=${PAIRS:-/work/runs9/pairs/synth-20.csv}
OUT=${OUT:-runs/sm}
INV=${INV:-runs/sm/inv}        # seeded by: cp -r /work/cache/inv-demo-room-clean runs/sm/inv
mkdir -p "$OUT"
[ -d "$INV" ] || cp -r /work/cache/inv-demo-room-clean "$INV"
common=(--pairs "$PAIRS" --features sift --match-cache /work/cache/demo-room-sift
        --inversion-cache "$INV" --workers 1 --threads 1 --method nerfels --model assets/demo/model.pt)
photo=(--option preset=noise --option reprojection=false)
# s4c (§3.46): a secant stage over 4 mm, then the solve as a secant over 1 mm; here both accept on the smoothed cost
s4c_sm=(--option lm_fd_schedule=0.004 --option lm_jacobian=secant --option lm_fd_step=0.001 --option lm_accept=smoothed)
s4c_ex=(--option lm_fd_schedule=0.004 --option lm_jacobian=secant --option lm_fd_step=0.001)  # exact acceptance
run() {  # name, then eval arguments
  local name=$1; shift
  [ -f "$OUT/$name/results.json" ] && { echo "skip $name"; return; }
  echo "$(date -u +%T) $name"
  nice -n 10 /usr/bin/time -v -o "$OUT/$name.time" env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
    PYTHONPATH=$PWD "$PY" -m nerfels.cli eval "$ROOM" "${common[@]}" "$@" --out "$OUT/$name" > "$OUT/$name.log" 2>&1
}
variants=${*:-"bc-pnp bc-gt bake-pnp bake-gt"}
for v in $variants; do
  case $v in
    bc-pnp)    run $v "${photo[@]}" "${s4c_sm[@]}" --option renderer=baked-colour ;;
    bc-gt)     run $v "${photo[@]}" "${s4c_sm[@]}" --option renderer=baked-colour --start gt ;;
    bake-pnp)  run $v "${photo[@]}" "${s4c_sm[@]}" ;;
    bake-gt)   run $v "${photo[@]}" "${s4c_sm[@]}" --start gt ;;
    bcex-pnp)  run $v "${photo[@]}" "${s4c_ex[@]}" --option renderer=baked-colour ;;  # exact acceptance, lm_jacobian=secant
    def-pnp)   run $v "${s4c_sm[@]}" ;;                                               # the defaults (joint, from PnP)
    costs-bc)  # the MLP density's cost (baked-colour) at the truth, PnP and each end, as it is and over the 1 mm stencil
      S=/work/runs12-saved/secantroom/sec
      nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" scripts/secant_costs.py "$ROOM" "$PAIRS" \
        $OUT/cost-bc.jsonl --match-cache /work/cache/demo-room-sift --inversion-cache "$INV" \
        --pnp /work/runs10/room-clean-sift-pnp/results.json --option renderer=baked-colour \
        --run bc-s4c1-gt=$S/bc-s4c1-gt/results.json --run bc-s4c1-pnp=$S/bc-s4c1-pnp/results.json \
        --run bc-sm-pnp=$OUT/bc-pnp/results.json --smooth 0.001 > $OUT/cost-bc.md ;;
    subset)    # the baselines on $PAIRS only: $OUT/base-{pnp,bcex-pnp,bcex-gt} (PnP, §3.46's exact-acceptance s4c)
      PAIRS=$PAIRS OUT=$OUT "$PY" - <<'PYEOF'
import csv, json, os
keep = {(r["ref"], r["query"]) for r in csv.DictReader(open(os.environ["PAIRS"]))}
S = "/work/runs12-saved/secantroom/sec/"
for name, src in [("pnp", "/work/runs10/room-clean-sift-pnp"), ("bcex-pnp", S + "bc-s4c1-pnp"), ("bcex-gt", S + "bc-s4c1-gt")]:
    d = json.load(open(src + "/results.json"))
    d["pairs"] = [p for p in d["pairs"] if (p["ref"], p["query"]) in keep]
    d.pop("summary", None)
    os.makedirs(f"{os.environ['OUT']}/base-{name}", exist_ok=True)
    json.dump(d, open(f"{os.environ['OUT']}/base-{name}/results.json", "w"))
PYEOF
      ;;
    report)    # the tables of §3.50 (after `subset`)
      B=$OUT/base
      nerfels() { PYTHONPATH=$PWD "$PY" -m nerfels.cli "$@"; }
      nerfels compare --overwrite $OUT/bc-pnp $B-bcex-pnp --baseline $B-pnp --out $OUT/cmp-pnp
      nerfels compare --overwrite $OUT/bc-pnp --baseline $B-bcex-pnp --out $OUT/cmp-exact
      PYTHONPATH=$PWD "$PY" scripts/refine_stops.py $B-bcex-pnp/results.json $OUT/bc-pnp/results.json
      PYTHONPATH=$PWD "$PY" scripts/start_pull.py $B-pnp/results.json $B-bcex-gt/results.json $OUT/bc-pnp/results.json \
        $B-bcex-gt/results.json $B-bcex-pnp/results.json ;;
    report-gt) # table 4: from both starts on $PAIRS (after `subset`; the run from PnP cut from BCPNP to $PAIRS)
      B=$OUT/base; BCPNP=${BCPNP:-runs/sm8/bc-pnp/results.json}
      PAIRS=$PAIRS BCPNP=$BCPNP OUT=$OUT "$PY" - <<'PYEOF'
import csv, json, os
keep = {(r["ref"], r["query"]) for r in csv.DictReader(open(os.environ["PAIRS"]))}
d = json.load(open(os.environ["BCPNP"]))
d["pairs"] = [p for p in d["pairs"] if (p["ref"], p["query"]) in keep]
d.pop("summary", None)
os.makedirs(f"{os.environ['OUT']}/sub-bc-pnp", exist_ok=True)
json.dump(d, open(f"{os.environ['OUT']}/sub-bc-pnp/results.json", "w"))
PYEOF
      PYTHONPATH=$PWD "$PY" scripts/start_pull.py $B-pnp/results.json $OUT/bc-gt/results.json $OUT/sub-bc-pnp/results.json \
        $B-bcex-gt/results.json $B-bcex-pnp/results.json
      PYTHONPATH=$PWD "$PY" scripts/refine_stops.py $B-bcex-gt/results.json $OUT/bc-gt/results.json ;;
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
done
