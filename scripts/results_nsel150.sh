#!/usr/bin/env bash
# docs/results.md §3.58: more Nerfels (n_select=24, the paper's 6 by default) on holo-150's 102 PnP solves
# (/work/runs9/pairs/holo-150-ok.csv), SIFT through /work/cache/hololens-000-sift, the shipped HoloLens
# model, the shared inversion cache /work/cache/inv-hololens.  The defaults from PnP (goal 2) and
# photometric only from the truth (goal 1), each with 6 and 24 Nerfels, beside PnP on the same 102 pairs.
# PARTS picks what runs (default: all of "pnp def gt extra"); the comparisons follow.
# Usage: bash scripts/results_nsel150.sh
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/n150}
PARTS=${PARTS:-pnp def gt extra}
mkdir -p "$OUT"
H=(/work/shared/data/hololens-000 --pairs /work/runs9/pairs/holo-150-ok.csv --features sift
   --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress)
NF=("${H[@]}" --method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens)
PHOTO=(--option preset=noise --option reprojection=false)
has() { [[ " $PARTS " == *" $1 "* ]]; }
if has pnp; then ev "$OUT/pnp" "${H[@]}" --method pnp; fi
if has def; then
  ev "$OUT/def6"  "${NF[@]}"
  ev "$OUT/def24" "${NF[@]}" --option n_select=24
fi
if has gt; then
  ev "$OUT/gt6"  "${NF[@]}" "${PHOTO[@]}" --start gt
  ev "$OUT/gt24" "${NF[@]}" "${PHOTO[@]}" --start gt --option n_select=24
fi
if has extra; then
  ev "$OUT/pnp24" "${NF[@]}" "${PHOTO[@]}" --option n_select=24
  ev "$OUT/def48" "${NF[@]}" --option n_select=48
fi

# the comparisons (each writes OUT/cmp-*/table.md; the paired section is printed)
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
done_() { grep -q '"complete": true' "$1/results.json" 2>/dev/null; }
cmp_() { local out=$1; shift; "${N[@]}" "$@" --out "$OUT/$out" > /dev/null
         echo "== $out"; sed -n '/^| run |  | pairs/,$p' "$OUT/$out/table.md" | grep -E '^\| |Holm'; }
P=$OUT/pnp
done_ $OUT/def24 && cmp_ cmp-def   $OUT/def6 $OUT/def24 --baseline $P --line 0.85
done_ $OUT/def24 && cmp_ cmp-def24-6 $OUT/def24 --baseline $OUT/def6
done_ $OUT/gt24  && cmp_ cmp-gt    $OUT/gt6 $OUT/gt24 --baseline $P --line 0.75
done_ $OUT/gt24  && cmp_ cmp-gt24-6 $OUT/gt24 --baseline $OUT/gt6
done_ $OUT/pnp24 && cmp_ cmp-pnp24 $OUT/pnp24 --baseline $P --line 0.75
done_ $OUT/def48 && cmp_ cmp-def48 $OUT/def48 --baseline $P --line 0.85
done_ $OUT/def48 && cmp_ cmp-def48-24 $OUT/def48 --baseline $OUT/def24

# where 24 helps in the defaults: the pairs split by PnP's own error against the photometric term's own
# minimum's distance from the truth (gt6 / gt24: the median, and each pair's own drift)
SPLIT=(env PYTHONPATH=$PWD "$PY" scripts/nsel150_split.py "$P")
ROWS=(--row "def6=$OUT/def6" --row "def24=$OUT/def24" --row "def24-vs-def6=$OUT/def24@$OUT/def6")
done_ $OUT/pnp24 && ROWS+=(--row "pnp24=$OUT/pnp24")
done_ $OUT/def48 && ROWS+=(--row "def48=$OUT/def48" --row "def48-vs-def24=$OUT/def48@$OUT/def24")
med() { "$PY" -c "import json,sys,numpy as np; p=[q for q in json.load(open('$1/results.json'))['pairs'] if q['status']=='ok']
print(f\"{np.median([q['r_err_deg'] for q in p]):.4f},{100*np.median([q['t_err_m'] for q in p]):.4f}\")"; }
if done_ $OUT/gt24; then
  for g in gt6 gt24; do
    echo "== split: cut at $g's median drift ($(med $OUT/$g))"; "${SPLIT[@]}" "${ROWS[@]}" --cut "$(med $OUT/$g)"
    echo "== split: cut at each pair's own $g drift"; "${SPLIT[@]}" "${ROWS[@]}" --cut-run "$OUT/$g"
  done
fi

# 24 against 6, binned by how many Nerfels the 24-run selected (one per 8x6 grid cell holding a PnP inlier)
BY=(--by-selected 0,12,20)
done_ $OUT/def24 && "${SPLIT[@]}" --row "def24-vs-def6=$OUT/def24@$OUT/def6" "${BY[@]}"
done_ $OUT/gt24  && "${SPLIT[@]}" --row "gt24-vs-gt6=$OUT/gt24@$OUT/gt6" "${BY[@]}"
done_ $OUT/pnp24 && "${SPLIT[@]}" --row "pnp24-vs-pnp=$OUT/pnp24" "${BY[@]}"
# n_select=48 selects every occupied cell: where def24 already did (fewer than 24), the same Nerfels
done_ $OUT/def48 && "$PY" - $OUT/def24 $OUT/def48 <<'SAME'
import json, sys
import numpy as np
a, b = ({(p["ref"], p["query"]): p for p in json.load(open(r + "/results.json"))["pairs"]} for r in sys.argv[1:])
under = [k for k in a if a[k]["extras"].get("n_selected", 0) < 24]
same = sum(np.array_equal(a[k]["T_query_ref"], b[k]["T_query_ref"]) for k in under)
print(f"def48 against def24 on the {len(under)} pairs where def24 selected fewer than 24: {same} poses bit for bit; "
      f"def48 selected more than 24 on {sum(b[k]['extras'].get('n_selected', 0) > 24 for k in b)} of {len(b)} pairs")
SAME

# how far each run moved from PnP, and how far apart the two starts' ends lie
for pr in "gt6 def6" "gt24 def24" "gt24 pnp24" "gt24 def48"; do set -- $pr
  done_ $OUT/$1 && done_ $OUT/$2 && "$PY" scripts/start_pull.py $P/results.json $OUT/$1/results.json $OUT/$2/results.json | tail -1
done

# per run: Nerfels selected, LM iterations (rejected), why it stopped; CPU s a pair
for r in pnp def6 def24 gt6 gt24 pnp24 def48; do
  done_ $OUT/$r || continue
  "$PY" - "$OUT/$r" "$(cpu $OUT/$r)" <<'STOPS'
import collections, json, sys
import numpy as np
run, cpu = sys.argv[1], float(sys.argv[2])
pairs = json.load(open(run + "/results.json"))["pairs"]
ok = [p for p in pairs if p["status"] == "ok"]
ex = [p.get("extras", {}) for p in ok]
line = f"{run}: {len(ok)} of {len(pairs)} ok; CPU {cpu:.1f} s, {cpu / len(pairs):.2f} s a pair"
if ex and "refine" in ex[0]:
    sel = [e.get("n_selected", 0) for e in ex]
    it = [e["refine"].get("iterations", 0) for e in ex]; rej = [e["refine"].get("rejected", 0) for e in ex]
    cap = ex[0].get("joint_config", {}).get("iters", "?")
    stops = collections.Counter(e["refine"].get("converged") or e["refine"].get("message")
                                or f"the {cap}-iteration cap" for e in ex)
    line += (f"; Nerfels selected median {np.median(sel):g} (min {min(sel)}); LM iterations median {np.median(it):g}"
             f" ({np.median(rej):g} rejected); stops: " + ", ".join(f"{k} {v}" for k, v in stops.most_common()))
print(line)
STOPS
done
