#!/bin/bash
# the §3.31 tables from runs/ab/*/results.json (row.py: PnP, before, after)
cd "$(dirname "$0")/.."; BASE=${BASE:-/work/runs9/base}; PY=${PYTHON:-python}
row() { local S=$1 B=$2 A=$3 L=$4; local b=runs/ab/$S-$B/results.json a=runs/ab/$S-$A/results.json
  [[ $B == base:* ]] && b=$BASE/$S-${B#base:}/results.json
  [[ -f $a && -f $b ]] && $PY scripts/ablate_row.py $BASE/$S-pnp/results.json $b $a "$L"; }
for S in ${SEQS:-H K S}; do
echo "### $S"
echo "| change (one switch) | pairs | PnP's error R / t | drift before (ratio) | drift after (ratio) | nearer after (R / t) | fallbacks before/after |"
echo "|---|---|---|---|---|---|---|"
row $S direct-p6 d6-robust-none "direct-p6: Student-t → least squares (robust=none)"
row $S direct-p6 d6-affine-off "direct-p6: per-frame gain + bias → none (affine_brightness=false)"
row $S direct-p6 d6-levels1 "direct-p6: 4 pyramid levels → 1 (levels=1)"
row $S direct-p6 d6-ps32 "direct-p6: 16 px windows → 32 px (patch_size=32)"
row $S direct-p6 d6-rgb "direct-p6: grey → RGB residuals (channels=rgb)"
row $S direct-p6 d6-sigma-start "direct-p6: scale per linearisation → per level start (sigma_update=start)"
row $S direct-p6 d6-centred "direct-p6: integer pixels → the patch grid, interpolated colour (patch_grid=centred)"
row $S direct-p6 d6-noedge "direct-p6: depth-edge mask → none (depth_edge=1e6)"
row $S direct-p6 d6-planarlike "direct-p6 → planar-like direct: all six switches above but the window"
row $S d6-planarlike d6-pl-affine "planar-like direct: + per-frame gain + bias"
row $S d6-planarlike d6-pl-student "planar-like direct: + Student-t (scale per level start)"
row $S d6-planarlike d6-pl-grey "planar-like direct: RGB → grey"
row $S d6-planarlike d6-pl-levels4 "planar-like direct: 1 → 4 pyramid levels"
row $S d6-planarlike d6-pl-integer "planar-like direct: patch grid → integer pixels"
row $S d6-planarlike d6-pl-sigmalin "planar-like direct: scale per level start → per linearisation"
row $S base:planar-gt planar-depth "planar: fronto → plane=depth (§3.16's switch)"
row $S planar-depth pd-ps16 "planar plane=depth: 32 px → 16 px patches (patch_size=16)"
row $S planar-depth pd-affine "planar plane=depth: + per-patch gain + bias (affine_brightness=true)"
row $S planar-depth pd-student-ish "planar plane=depth: least squares → Cauchy, scale sqrt(5) MAD sigma, fixed"
row $S planar-depth pd-blur "planar plane=depth: + coarse to fine blur_sigmas=4,2,1,0"
row $S pd-ps16 pd16-affine "planar 16 px: + per-patch gain + bias"
row $S pd-ps16 pd16-cauchy "planar 16 px: least squares → Cauchy sqrt(5) MAD sigma, fixed"
row $S pd-ps16 pd16-student "planar 16 px: least squares → robust_photo=student-t (new)"
row $S pd16-affine pd16-affine-student "planar 16 px + per-patch affine: → robust_photo=student-t"
row $S base:simulated-gt sim-student "simulated: → robust_photo=student-t"
row $S base:simulated-gt sim-affine "simulated: + per-patch gain + bias"
row $S sim-affine sim-affine-student "simulated + per-patch affine: → robust_photo=student-t"
row $S base:nerfels-gt nerfels-student "nerfels (shipped model): → robust_photo=student-t"
row $S base:nerfels-gt nerfels-affine "nerfels (shipped model): + per-patch gain + bias"
row $S direct-p6 pd16-affine "direct-p6 against planar 16 px + per-patch affine (before = direct)"
row $S direct-p6 planar-depth "direct-p6 against planar plane=depth 32 px (before = direct)"
done
