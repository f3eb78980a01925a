#!/usr/bin/env bash
# docs/results.md §3.65 "Brightness and Student-t with 24 patches on the room (session 15)": the bst*
# grid (/work/notes/s15/_common.md) on the demo room synth-20 (/work/runs9/demo-room, PnP
# /work/runs9/base/R-pnp: 0.165 deg / 0.98 cm on 20 of 20), SIFT through /work/cache/demo-room-sift.
#   configurations  b0: no brightness, least squares (preset=noise as it is); bp: brightness=patch +
#                   robust_photo=student-t; bf: brightness=frame-rgb + robust_photo=student-t;
#                   (extra) bpo: brightness=patch alone; bto: robust_photo=student-t alone
#   patches         6 (default), 24 (n_select=24)
#   starts          gt: photometric only from the truth (goal 1); pnp: photometric only from PnP;
#                   def: the defaults (the joint `fast` LM) from PnP with the options added (goal 2)
#   renderers       nrf (nerfels, assets/demo/model.pt, /work/cache/inv-room), sim (simulated), pl (planar)
#   solver          plain LM; s4c (§3.47's secant LM) for the best plain configuration
# Folders: $OUT/R-<renderer><n>-<config>[-s4c]-<start>; the antialiased room's under $OUT/aa-...
#   bash scripts/results_bstR.sh check            # the first 3 pairs of session 14's saved b0 runs, rerun
#   PARTS="nrf sim pl" bash scripts/results_bstR.sh     # the grid, in this order (runs resume)
#   BEST="24 bf" PARTS=s4c bash scripts/results_bstR.sh  # s4c for the best plain configuration
#   BEST="24 bf" PARTS=aa bash scripts/results_bstR.sh   # it and its b0 twin on the antialiased room
#   PARTS=report bash scripts/results_bstR.sh     # the comparisons (nerfels compare), stops, the two ends
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh   # ev OUT ARGS (skipped when complete; nice, one thread, OUT.time), cpu OUT
OUT=${OUT:-runs/bstR}
mkdir -p "$OUT"
P20=/work/runs9/pairs/synth-20.csv; PNP=/work/runs9/base/R-pnp
S14=/work/runs14-saved/nselpatch/np14; S14AA=/work/runs14-saved/antialias
ROOM=(/work/runs9/demo-room --pairs "$P20" --features sift --match-cache /work/cache/demo-room-sift
      --workers 1 --threads 1 --no-progress)
NRF=(--method nerfels --model assets/demo/model.pt --inversion-cache /work/cache/inv-room)
PHOTO=(--option preset=noise --option reprojection=false)
S4C=(--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001)
opts() { case $1 in  # a configuration's options
  b0) ;;
  bp) echo "--option brightness=patch --option robust_photo=student-t" ;;
  bf) echo "--option brightness=frame-rgb --option robust_photo=student-t" ;;
  bpo) echo "--option brightness=patch" ;;
  bto) echo "--option robust_photo=student-t" ;;
  *) echo "unknown configuration $1" >&2; exit 2 ;; esac; }
sel() { [ "$1" = 6 ] || echo "--option n_select=$1"; }
meth() { case $1 in nrf) echo "${NRF[*]}" ;; sim) echo "--method simulated" ;; pl) echo "--method planar" ;; esac; }
start() { case $1 in gt) echo "${PHOTO[*]} --start gt" ;; pnp) echo "${PHOTO[*]}" ;; def) ;; esac; }
# run R N CONFIG START [s4c]: one eval of the grid
run() {
  local s=""; [ "${5:-}" = s4c ] && s="-s4c"
  # shellcheck disable=SC2046
  ev "$OUT/R-$1$2-$3$s-$4" "${ROOM[@]}" $(meth "$1") $(start "$4") $(sel "$2") $(opts "$3") \
    $([ -n "$s" ] && echo "${S4C[*]}")
  echo "R-$1$2-$3$s-$4 $(cpu "$OUT/R-$1$2-$3$s-$4") CPU s"
}
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
done_run() { grep -q '"complete": true' "$1/results.json" 2>/dev/null; }
# the b0 runs session 14 saved (read-only): linked under this grid's names, after `check`
link_b0() {
  for pair in "nrf6-b0-gt:$S14/R-nrf6-gt" "nrf24-b0-gt:$S14/R-nrf24-gt" "nrf6-b0-def:$S14/R-nrf6-def" \
      "nrf24-b0-def:$S14/R-nrf24-def" "sim6-b0-def:$S14/R-sim6-def" "sim24-b0-def:$S14/R-sim24-def" \
      "sim6-b0-gt:$S14AA/aa/pt-simulated-6" "sim24-b0-gt:$S14AA/aa/pt-simulated-24" \
      "pl6-b0-gt:$S14AA/aa/pt-planar-6" "pl24-b0-gt:$S14AA/aa/pt-planar-24"; do
    local name=${pair%%:*} src=${pair#*:}
    [ -e "$OUT/R-$name" ] || ln -s "$src" "$OUT/R-$name"
    [ -e "$OUT/R-$name.time" ] || ln -s "$src.time" "$OUT/R-$name.time"
  done
}

for part in ${PARTS:-check nrf sim pl}; do case $part in
check)  # today's main on the first 3 pairs of each saved b0 run: the same poses?
  mkdir -p "$OUT/check"
  ev "$OUT/check/nrf6-b0-gt"  "${ROOM[@]}" "${NRF[@]}" "${PHOTO[@]}" --start gt --max-pairs 3
  ev "$OUT/check/nrf24-b0-gt" "${ROOM[@]}" "${NRF[@]}" "${PHOTO[@]}" --start gt --option n_select=24 --max-pairs 3
  ev "$OUT/check/nrf24-b0-def" "${ROOM[@]}" "${NRF[@]}" --option n_select=24 --max-pairs 3
  ev "$OUT/check/sim24-b0-gt" "${ROOM[@]}" --method simulated "${PHOTO[@]}" --start gt --option n_select=24 --max-pairs 3
  for c in nrf6-b0-gt:$S14/R-nrf6-gt nrf24-b0-gt:$S14/R-nrf24-gt nrf24-b0-def:$S14/R-nrf24-def \
      sim24-b0-gt:$S14AA/aa/pt-simulated-24; do
    "$PY" /work/notes/agree.py "$OUT/check/${c%%:*}" "${c#*:}" | tail -1
  done
  link_b0 ;;
nrf)  # the Nerfels: goal 1 (gt), from PnP, goal 2 (def); 24 first
  for st in ${NRFSTARTS:-gt def pnp}; do for n in 24 6; do for c in ${CONFIGS:-bp bf}; do run nrf $n $c $st; done
    if [ "$st" = pnp ]; then run nrf $n b0 pnp; fi; done; done ;;
sim)
  for st in ${SIMSTARTS:-gt def pnp}; do for n in 24 6; do for c in ${CONFIGS:-bp bf}; do run sim $n $c $st; done
    if [ "$st" = pnp ]; then run sim $n b0 pnp; fi; done; done ;;
pl)   # planar with 24 only
  for st in ${PLSTARTS:-gt def pnp}; do for c in ${CONFIGS:-bp bf}; do run pl 24 $c $st; done
    if [ "$st" != gt ]; then run pl 24 b0 $st; fi; done ;;
extra)  # is the pair still needed together with 24? brightness alone, Student-t alone
  for c in bpo bto; do run nrf 24 $c gt; done ;;
stop)  # the defaults without fast's stopping rule (lm_gain_tol=0, the other settings fast's): do they
       # then follow the photometric term, which holds 30-60x the keypoints' information at PnP?
  for c in ${STOPCONFIGS:-bp b0}; do
    # shellcheck disable=SC2046
    ev "$OUT/R-nrf24-$c-def-g0" "${ROOM[@]}" "${NRF[@]}" --option n_select=24 $(opts "$c") --option lm_gain_tol=0
    echo "R-nrf24-$c-def-g0 $(cpu "$OUT/R-nrf24-$c-def-g0") CPU s"
  done ;;
s4c)  # BEST="N CONFIG" (and its b0 twin), from the truth and the defaults
  read -r n c <<< "${BEST:?BEST=\"N CONFIG\"}"
  for st in ${S4CSTARTS:-gt def}; do run nrf "$n" "$c" "$st" s4c; run nrf "$n" b0 "$st" s4c; done ;;
aa)   # the antialiased room (§3.61): the best configuration and its b0 twin, from the truth, its own
      # SIFT matches; copies of session 14's room, match and inversion caches (the saved folder is read-only)
  read -r n c <<< "${BEST:?BEST=\"N CONFIG\"}"
  A=$OUT/aa; mkdir -p "$A"
  [ -d "$A/room-aa" ] || cp -r "$S14AA/room-aa" "$A/room-aa"
  [ -d "$A/sift" ] || cp -r "$S14AA/aa/sift" "$A/sift"
  [ -d "$A/inv" ] || cp -r "$S14AA/aa/inv" "$A/inv"
  AAR=("$A/room-aa" --pairs "$P20" --features sift --match-cache "$A/sift" --workers 1 --threads 1 --no-progress)
  AANRF=(--method nerfels --model assets/demo/model.pt --inversion-cache "$A/inv")
  # PnP on the copy (compare judges runs of one dataset path): the saved aa-pnp's poses?
  ev "$A/pnp" "${AAR[@]}" --method pnp
  "$PY" /work/notes/agree.py "$A/pnp" "$S14AA/aa/aa-pnp" | tail -1
  # shellcheck disable=SC2046
  ev "$A/nrf$n-$c-gt" "${AAR[@]}" "${AANRF[@]}" "${PHOTO[@]}" --start gt $(sel "$n") $(opts "$c")
  echo "aa nrf$n-$c-gt $(cpu "$A/nrf$n-$c-gt") CPU s"
  # the b0 twin is session 14's aa-nerfels-$n (§3.61): its first 3 pairs rerun here (AAB0=full reruns all 20)
  # shellcheck disable=SC2046
  ev "$A/check-nrf$n-b0-gt" "${AAR[@]}" "${AANRF[@]}" "${PHOTO[@]}" --start gt $(sel "$n") --max-pairs 3
  "$PY" /work/notes/agree.py "$A/check-nrf$n-b0-gt" "$S14AA/aa/aa-nerfels-$n" | tail -1
  if [ "${AAB0:-}" = full ]; then ev "$A/nrf$n-b0-gt" "${AAR[@]}" "${AANRF[@]}" "${PHOTO[@]}" --start gt $(sel "$n"); fi
  for cc in ${AADEF:-}; do  # the defaults on the AA room, when asked
    # shellcheck disable=SC2046
    ev "$A/nrf$n-$cc-def" "${AAR[@]}" "${AANRF[@]}" $(sel "$n") $(opts "$cc")
  done ;;
diag)  # nerfels diagnose on the first DIAG_PAIRS pairs: the defaults (joint, from PnP) with 24 Nerfels,
       # b0 against bp: each term's information and first-order shift at the truth, the start and the end
  for c in ${DIAGCONFIGS:-b0 bp}; do mkdir -p "$OUT/diag-nrf24-$c"
    tail -n +2 "$P20" | head -"${DIAG_PAIRS:-8}" | while IFS=, read -r ref query _; do
      o=$OUT/diag-nrf24-$c/${ref}_${query}; [ -f "$o/diagnosis.json" ] && continue
      # shellcheck disable=SC2046
      nice -n 10 /usr/bin/time -v -o "$o.time" env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m nerfels.cli diagnose \
        /work/runs9/demo-room --ref "$ref" --query "$query" "${NRF[@]}" --features sift \
        --match-cache /work/cache/demo-room-sift --option n_select=24 $(opts "$c") --slice-n 3 --threads 1 \
        --out "$o" > "$o.log" 2>&1 || echo "diagnose failed: $o"
    done
  done
  "$PY" - "$OUT"/diag-nrf24-* <<'PYEOF'
import glob, json, sys
import numpy as np
# per configuration, medians over the pairs: the photometric / reprojection information ratio (fisher
# traces) at PnP's start, each term's first-order shift -H^-1 g and implied sd (norm of the 3 axes) at
# the truth, and how far the end lies from the start
for d in sys.argv[1:]:
    docs = [json.load(open(f)) for f in sorted(glob.glob(f"{d}/*/diagnosis.json"))]
    if not docs:
        continue
    med = lambda xs: float(np.median(xs))  # noqa: E731
    ph = [x["at"]["gt"]["terms"]["photometric"] for x in docs]
    rp = [x["at"]["gt"]["terms"]["reprojection"] for x in docs]
    print(f"{d.split('/')[-1]} ({len(docs)} pairs): info ratio at the start R {med([x['ratio']['start']['trace_r'] for x in docs]):.3g}"
          f" t {med([x['ratio']['start']['trace_t'] for x in docs]):.3g}; at the truth: photometric shift R"
          f" {med([t['shift_r_deg'] for t in ph]):.3f} deg / t {100 * med([t['shift_t_m'] for t in ph]):.2f} cm, sd R"
          f" {med([np.linalg.norm(t['sigma_r_deg']) for t in ph]):.3f} / t {100 * med([np.linalg.norm(t['sigma_t_m']) for t in ph]):.2f};"
          f" reprojection shift R {med([t['shift_r_deg'] for t in rp]):.3f} / t {100 * med([t['shift_t_m'] for t in rp]):.2f},"
          f" sd R {med([np.linalg.norm(t['sigma_r_deg']) for t in rp]):.3f} / t {100 * med([np.linalg.norm(t['sigma_t_m']) for t in rp]):.2f};"
          f" end error R {med([x['errors']['final']['r_err_deg'] for x in docs]):.3f} (start {med([x['errors']['start']['r_err_deg'] for x in docs]):.3f})")
    # the photometric shift in units of its own implied sd, per pair (pair order: the files' names)
    zr = [t["shift_r_deg"] / np.linalg.norm(t["sigma_r_deg"]) for t in ph]
    zt = [t["shift_t_m"] / np.linalg.norm(t["sigma_t_m"]) for t in ph]
    print(f"  photometric shift / sd per pair: median R {med(zr):.2f} t {med(zt):.2f}; R {' '.join(f'{z:.2f}' for z in zr)}")
    st = [x["at"]["start"]["terms"] for x in docs]
    print(f"  at PnP's start, first-order shift R: photometric {med([t['photometric']['shift_r_deg'] for t in st]):.3f},"
          f" joint {med([t['joint']['shift_r_deg'] for t in st]):.3f}, reprojection {med([t['reprojection']['shift_r_deg'] for t in st]):.3f}")
PYEOF
  ;;
report)
  have() { local r; for r in "$@"; do done_run "$OUT/$r" && echo "$OUT/$r"; done; return 0; }
  # cmpt RUN... --baseline B [--line L] --out O: nothing when there is no run or B is not complete
  cmpt() { local o=${*: -1} a b=""; [[ $# -gt 4 && $1 != --* ]] || return 0
    for a in "$@"; do [ "$b" = next ] && { b=$a; break; }; [ "$a" = --baseline ] && b=next; done
    done_run "$b" || return 0; "${N[@]}" "$@" > /dev/null
    echo "== $o"; sed -n '/^| run |  | pairs/,$p' "$o/table.md" | grep -E '^\| |Holm'; }
  for r in nrf sim pl; do
    G=$(have R-${r}{24,6}-{b0,bp,bf,bpo,bto}{,-s4c}-gt); P=$(have R-${r}{24,6}-{b0,bp,bf}{,-s4c}-pnp)
    D=$(have R-${r}{24,6}-{b0,bp,bf}{,-s4c}-def)
    cmpt $G $P --baseline $PNP --line 0.75 --out "$OUT/cmp-$r-g1"
    cmpt $D --baseline $PNP --line 0.85 --out "$OUT/cmp-$r-g2"
    # against the b0 run of the same renderer / n / start / solver
    for n in 24 6; do for st in gt pnp def; do for s in "" -s4c; do
      cmpt $(have R-$r$n-{bp,bf,bpo,bto}$s-$st) --baseline "$OUT/R-$r$n-b0$s-$st" --out "$OUT/cmp-$r$n$s-$st-b0"
    done; done; done
    # 24 against 6, same configuration and start
    for c in b0 bp bf; do for st in gt pnp def; do
      cmpt $(have R-${r}24-$c-$st) --baseline "$OUT/R-${r}6-$c-$st" --out "$OUT/cmp-$r-$c-$st-n6"
    done; done
  done
  # the defaults without lm_gain_tol against PnP and against the same configuration with it
  cmpt $(have R-nrf24-{b0,bp,bf}-def-g0) --baseline $PNP --line 0.85 --out "$OUT/cmp-nrf-g0-pnp"
  for c in b0 bp bf; do cmpt $(have R-nrf24-$c-def-g0) --baseline "$OUT/R-nrf24-$c-def" --out "$OUT/cmp-nrf24-$c-g0"; done
  cmpt $(have R-nrf24-{bp,bf}-def-g0) --baseline "$OUT/R-nrf24-b0-def-g0" --out "$OUT/cmp-nrf24-g0-b0"
  # s4c against the plain LM, same configuration
  for f in "$OUT"/R-*-s4c-*; do [[ $f == *.time || $f == *.log ]] && continue; done_run "$f" || continue
    p=${f/-s4c/}; cmpt "$f" --baseline "$p" --out "$OUT/cmp-$(basename "$f")-plain"; done
  echo "== one row a run (scripts/bstR_rows.py)"
  for r in nrf sim pl; do
    b0s=(); for f in "$OUT"/cmp-${r}{24,6}{,-s4c}-{gt,pnp,def}-b0; do [ -f "$f/compare.json" ] && b0s+=(--b0 "$f"); done
    pn=(); for f in "$OUT"/cmp-$r-g1 "$OUT"/cmp-$r-g2; do [ -f "$f/compare.json" ] && pn+=(--pnp "$f"); done
    rs=$(have R-${r}{24,6}-{b0,bp,bf,bpo,bto}{,-s4c}-{gt,pnp,def} R-${r}24-{b0,bp,bf}-def-g0)
    for f in "$OUT"/cmp-nrf-g0-pnp "$OUT"/cmp-nrf24-g0-b0; do [ "$r" = nrf ] && [ -f "$f/compare.json" ] && { [[ $f == *pnp ]] && pn+=(--pnp "$f") || b0s+=(--b0 "$f"); }; done
    [ -n "$rs" ] && "$PY" scripts/bstR_rows.py "${pn[@]}" "${b0s[@]}" $rs
  done
  echo "== the two ends (from the truth, from PnP): one minimum?"
  for r in nrf sim pl; do for n in 24 6; do for c in b0 bp bf; do
    done_run "$OUT/R-$r$n-$c-gt" && done_run "$OUT/R-$r$n-$c-pnp" && \
      "$PY" /work/notes/agree.py "$OUT/R-$r$n-$c-gt" "$OUT/R-$r$n-$c-pnp" | tail -1 | sed "s|^|R-$r$n-$c: |"
  done; done; done
  echo "== how they stopped"
  "$PY" scripts/refine_stops.py $(for f in "$OUT"/R-*; do [[ $f == *.time || $f == *.log ]] || { done_run "$f" && echo "$f/results.json"; }; done)
  if [ -d "$OUT/aa" ]; then
    A=$OUT/aa
    cmpt $(for r in "$A"/nrf*-gt; do done_run "$r" && echo "$r"; done) --baseline "$A/pnp" --line 0.75 --out "$A/cmp-aa-g1"
    # against session 14's b0 run on the antialiased room (another dataset path: pair by pair)
    for r in "$A"/nrf*-gt; do done_run "$r" || continue; n=${r#"$A"/nrf}; n=${n%%-*}
      "$PY" scripts/antialias_report.py pairs "$S14AA/aa/aa-nerfels-$n" "$r"; done
    for r in "$A"/nrf*-gt; do done_run "$r" || continue; case $r in *-b0-*) continue ;; esac
      b=$A/nrf${r#"$A"/nrf}; b=${b/-bp-/-b0-}; b=${b/-bf-/-b0-}
      done_run "$b" && cmpt "$r" --baseline "$b" --out "$A/cmp-$(basename "$r")-b0"; done
    for r in "$A"/nrf*-*; do [[ $r == *.time || $r == *.log ]] || { done_run "$r" && echo "$(basename "$r") $(cpu "$r") CPU s"; }; done
  fi
  for t in "$OUT"/R-*.time; do r=${t%.time}; if done_run "$r"; then echo "$(basename "$r") $(cpu "$r") CPU s"; fi; done ;;
*) echo "unknown part $part" >&2; exit 2 ;;
esac; done
