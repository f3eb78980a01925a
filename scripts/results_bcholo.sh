#!/bin/bash
# docs/results.md §3.52: the MLP's density (`renderer=baked-colour`: MLP density, grid colour) on HoloLens,
# plain and with a secant LM (s4c), issue 20 goals 1 and 2.
# Runs from the worktree root; every run under runs/bh/, one at a time, nice -n 10, one worker, one thread.
#   PARTS=time1 bash scripts/results_bcholo.sh     # one pair (holo-22's first), plain and s4c from the truth: the CPU a pair
#   bash scripts/results_bcholo.sh                 # holo-22: goal 1, photometric only from the truth, plain (PARTS=g1gt)
#   PARTS=g1pnp bash scripts/results_bcholo.sh     # holo-22: photometric only from PnP, plain
#   PARTS=s4c K22=11 bash scripts/results_bcholo.sh   # the same two with s4c, on holo-22's first 11 pairs (all 22 without K22)
#   PARTS=g2 bash scripts/results_bcholo.sh        # holo-22: the defaults (joint, from PnP), plain; G2S4C=1 adds s4c
#   PARTS=h150 N150=K bash scripts/results_bcholo.sh  # holo-150's 102 PnP solves from the truth with s4c (the first K of them if N150 is set)
#   PARTS=report bash scripts/results_bcholo.sh    # the tables of §3.52 (compare, start_pull, refine_stops)
# s4c = --option lm_fd_schedule=0.004 --option lm_jacobian=secant --option lm_fd_step=0.001
set -u
cd "${ROOT:-$(dirname "$0")/..}"   # ROOT: the worktree, when a copy of this script runs
source scripts/runs.sh    # ev OUT ARGS (nice, one thread, /usr/bin/time -v into OUT.time), cpu OUT
N="nice -n 10 env PYTHONPATH=$PWD $PY -m nerfels.cli"
P=/work/runs9/pairs; O=runs/bh; SH=/work/runs12-saved/secantholo/sh; S11=/work/runs11-saved/paired/s11; B=/work/runs9/base
REF=/work/runs10-saved/pgt/pgt/H-ref-poses.json
mkdir -p $O
[ -d $O/inv ] || cp -r $SH/inv $O/inv    # the CLI adds its misses to the cache: a private copy of §3.47's
MODEL="--model assets/models/hololens-000/model.pt --inversion-cache $O/inv"
COMMON="--features sift --workers 1 --threads 1 --no-progress --method nerfels --option renderer=baked-colour"
HD="../shared/data/hololens-000 --match-cache /work/cache/hololens-000-sift $COMMON $MODEL"
H="$HD --pairs $P/holo-22.csv"
PHOTO="--option preset=noise --option reprojection=false"
s4c="--option lm_fd_schedule=0.004 --option lm_jacobian=secant --option lm_fd_step=0.001"
cmp() { $N compare --overwrite "$@" > /dev/null && sed -n '/^## Paired/,$p' "${@: -1}/table.md" | grep -E '^\| |Holm'; }
for part in ${PARTS:-g1gt}; do case $part in
time1)
  [ -f $O/holo-1.csv ] || head -2 $P/holo-22.csv > $O/holo-1.csv
  ev $O/T1-plain-gt $HD --pairs $O/holo-1.csv $PHOTO --start gt
  ev $O/T1-s4c-gt   $HD --pairs $O/holo-1.csv $PHOTO $s4c --start gt
  ;;
g1gt)
  ev $O/H-bc-gt     $H $PHOTO --start gt
  ;;
g1pnp)
  ev $O/H-bc-pnp     $H $PHOTO
  ;;
s4c)
  # the secant runs, from the truth then from PnP: all 22 pairs, or holo-22's first K if K22=K (a subset, stated as such;
  # session 13 ran K22=11: ~50 CPU s a pair)
  F=$P/holo-22.csv; X=""
  if [ -n "${K22:-}" ]; then F=$O/holo-22-first$K22.csv; X=-first$K22; head -$((K22 + 1)) $P/holo-22.csv > $F; fi
  ev $O/H-bc-s4c-gt$X  $HD --pairs $F $PHOTO $s4c --start gt
  ev $O/H-bc-s4c-pnp$X $HD --pairs $F $PHOTO $s4c
  ;;
g2)
  ev $O/H-bc-def $H
  [ -n "${G2S4C:-}" ] && ev $O/H-bc-def-s4c $H $s4c
  ;;
h150)
  # holo-150's 102 PnP solves (§3.47's file); N150=K keeps the first K of them (a subset, stated as such)
  F=$SH/holo-150-pnp102.csv
  if [ -n "${N150:-}" ]; then F=$O/holo-150-first${N150}of102.csv; head -$((N150 + 1)) $SH/holo-150-pnp102.csv > $F; fi
  ev $O/H150-bc-s4c-gt${N150:+-$N150} $HD --pairs $F $PHOTO $s4c --start gt
  ;;
smoothlm)
  # one run of smoothlm's LM (accepts on the smoothed cost) with baked-colour from PnP, photometric only, if it is on main
  ev $O/H-bc-smoothlm-pnp $H $PHOTO ${SMOOTHLM_OPTS:?set SMOOTHLM_OPTS to its options}
  ;;
report)
  X=${K22:+-first$K22}    # the s4c runs' suffix (K22 as they were run)
  echo "## goal 1, holo-22, against the truth (photometric only, from the truth and from PnP; 22 pairs)"
  G1="$SH/H-plain-gt $SH/H-s4c-gt $O/H-bc-gt $SH/H-plain-pnp $SH/H-s4c-pnp $O/H-bc-pnp"
  cmp $B/H-pnp $G1 --baseline $B/H-pnp --line 0.75 --out $O/cmp-H-g1
  echo "## goal 1, holo-22, against §3.39's reference"
  cmp $B/H-pnp $G1 --baseline $B/H-pnp --line 0.75 --reference $REF --out $O/cmp-H-g1-ref
  echo "## baked-colour against the bake, same start"
  cmp $O/H-bc-gt --baseline $SH/H-plain-gt --out $O/cmp-bc-bake-gt
  cmp $O/H-bc-pnp --baseline $SH/H-plain-pnp --out $O/cmp-bc-bake-pnp
  cmp $O/H-bc-gt --baseline $SH/H-s4c-gt --out $O/cmp-bc-bakes4c-gt
  cmp $O/H-bc-pnp --baseline $SH/H-s4c-pnp --out $O/cmp-bc-bakes4c-pnp
  echo "## the two starts (22 pairs)"
  $PY scripts/start_pull.py $B/H-pnp/results.json $SH/H-plain-gt/results.json $SH/H-plain-pnp/results.json \
    $SH/H-s4c-gt/results.json $SH/H-s4c-pnp/results.json $O/H-bc-gt/results.json $O/H-bc-pnp/results.json \
    $O/H-bc-gt/results.json $O/H-bc-def/results.json
  RUNS=$(for r in $O/H-bc-*/; do [ -f $r/results.json ] && echo ${r%/}; done)
  $PY scripts/refine_stops.py $(for r in $RUNS; do echo $r/results.json; done) $S11/H-nerfels-def/results.json
  for r in $RUNS; do
    n=$($PY -c "import json, sys; print(sum(p['status'] == 'ok' for p in json.load(open(sys.argv[1]))['pairs']))" $r/results.json)
    echo "CPU $r: $(cpu $r) s over $n pairs"; done
  if [ -d $O/H-bc-s4c-gt$X ]; then
    # the s4c runs' pairs only: every other run cut to them (runs/bh/sub/), so each paired row is over the same pairs
    $PY - $O/H-bc-s4c-gt$X $O/sub $O/H-bc-s4c-gt$X $B/H-pnp $SH/H-s4c-gt $SH/H-s4c-pnp $O/H-bc-gt $O/H-bc-pnp $O/H-bc-s4c-pnp$X <<'PYEOF'
import json, os, sys
keep = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1] + "/results.json"))["pairs"]}
for run in sys.argv[3:]:
    if not os.path.isdir(run): continue
    d = json.load(open(run + "/results.json")); d["pairs"] = [p for p in d["pairs"] if (p["ref"], p["query"]) in keep]
    out = os.path.join(sys.argv[2], os.path.basename(run)); os.makedirs(out, exist_ok=True)
    json.dump(d, open(out + "/results.json", "w"))
print(len(keep), "pairs: the s4c runs' subset")
PYEOF
    U=$O/sub; SG="$U/H-s4c-gt $U/H-bc-gt $U/H-bc-s4c-gt$X"; SP="$U/H-s4c-pnp $U/H-bc-pnp"; [ -d $U/H-bc-s4c-pnp$X ] && SP="$SP $U/H-bc-s4c-pnp$X"
    echo "## s4c on its subset, against PnP (truth / reference)"
    cmp $U/H-pnp $SG $SP --baseline $U/H-pnp --line 0.75 --out $O/cmp-sub-g1
    cmp $U/H-pnp $SG $SP --baseline $U/H-pnp --line 0.75 --reference $REF --out $O/cmp-sub-g1-ref
    echo "## s4c against plain baked-colour, and against the bake's s4c"
    cmp $U/H-bc-s4c-gt$X --baseline $U/H-bc-gt --out $O/cmp-sub-s4c-plain-gt
    cmp $U/H-bc-s4c-gt$X --baseline $U/H-bc-gt --reference $REF --out $O/cmp-sub-s4c-plain-gt-ref
    cmp $U/H-bc-s4c-gt$X --baseline $U/H-s4c-gt --out $O/cmp-sub-s4c-bake-gt
    if [ -d $U/H-bc-s4c-pnp$X ]; then
      cmp $U/H-bc-s4c-pnp$X --baseline $U/H-bc-pnp --out $O/cmp-sub-s4c-plain-pnp
      cmp $U/H-bc-s4c-pnp$X --baseline $U/H-bc-pnp --reference $REF --out $O/cmp-sub-s4c-plain-pnp-ref
      cmp $U/H-bc-s4c-pnp$X --baseline $U/H-s4c-pnp --out $O/cmp-sub-s4c-bake-pnp
      $PY scripts/start_pull.py $U/H-pnp/results.json $U/H-bc-gt/results.json $U/H-bc-pnp/results.json \
        $U/H-bc-s4c-gt$X/results.json $U/H-bc-s4c-pnp$X/results.json $U/H-s4c-gt/results.json $U/H-s4c-pnp/results.json; fi; fi
  echo "## goal 2, holo-22 (the defaults, from PnP)"
  G2=$(ls -d $O/H-bc-def*/ | sed "s:/$::")
  cmp $B/H-pnp $S11/H-nerfels-def $SH/H-def-s4c $G2 --baseline $B/H-pnp --line 0.85 --out $O/cmp-H-g2
  cmp $B/H-pnp $S11/H-nerfels-def $SH/H-def-s4c $G2 --baseline $B/H-pnp --line 0.85 --reference $REF --out $O/cmp-H-g2-ref
  cmp $G2 --baseline $S11/H-nerfels-def --out $O/cmp-H-g2-bake
  for r in $O/H150-bc-s4c-gt*; do [ -d $r ] || continue; case $r in *.log|*.time) continue;; esac
    echo "## goal 1, holo-150 ($r)"
    cmp $S11/H150-pnp $SH/H150-s4c-gt $r --baseline $S11/H150-pnp --line 0.75 --out $O/cmp-H150-g1
    cmp $r --baseline $SH/H150-s4c-gt --out $O/cmp-H150-bc-bake; done
  ;;
esac; done
echo "done ${PARTS:-g1gt} $(date +%T)"
