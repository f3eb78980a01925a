# scripts/runs.sh: the one `nerfels eval` runner the results_*.sh scripts source
# (`source "$(dirname "$0")/runs.sh"`), so each script holds only its runs.
#
#   ev OUT ARGS...   `nerfels eval ARGS --out OUT`, skipped when OUT/results.json is already
#                    complete; one thread, `nice -n 10`, the log in OUT.log and `/usr/bin/time -v`
#                    (CPU seconds: user + system) in OUT.time.
#   cpu OUT          the CPU seconds of OUT's run, from OUT.time.
#   evp PAIRS OUT ARGS...  `ev` on one stage's pairs file PAIRS (a subset of the run's pairs), resuming
#                    OUT (which must hold only pairs of PAIRS: `nerfels eval` refuses others), skipped
#                    when OUT is complete and holds every pair of PAIRS; each stage's `/usr/bin/time`
#                    in OUT.time.STAGE, the log appended to OUT.log.
#   cpus OUT         the CPU seconds of OUT's run summed over its stages (every OUT.time*).
#
# The reliability scripts (results_reliab1*.sh, docs/testing.md) share three more:
#   timed DIR NAME CMD...  CMD at `nice -n 10`, one thread, PYTHONPATH=$PWD, `/usr/bin/time -v` in
#                    DIR/NAME.time (`cpu DIR/NAME`).
#   plants_run DIR FILE  every plant of every plant file applies (DIR/check.txt), then FILE's plants,
#                    each against its tests (DIR/plants-sNN.md for plants_sNN.py; the time in DIR/plants.time).
#   fail_before REV DIR K FILES...  this checkout's test FILES copied over `git archive REV` (DIR/before)
#                    and the tests `-k K` run there: tests written for a fix must fail there
#                    (DIR/before.txt, its last 40 lines).
#
# PY is the interpreter (default /work/main/.venv/bin/python, this repo's development venv); the
# CLI runs from the current directory's checkout (PYTHONPATH=$PWD).
PY=${PY:-/work/main/.venv/bin/python}

ev() {
  local out=$1; shift
  if grep -q '"complete": true' "$out/results.json" 2>/dev/null; then echo "have $out"; return; fi
  mkdir -p "$(dirname "$out")"
  echo "$(date -u +%T) $out"
  nice -n 10 /usr/bin/time -v -o "$out.time" env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
    PYTHONPATH=$PWD "$PY" -m nerfels.cli eval "$@" --out "$out" > "$out.log" 2>&1
}

cpu() {
  awk -F': ' '/User time|System time/ {s += $2} END {printf "%.1f\n", s}' "$1.time"
}

# evp PAIRS OUT ARGS: ev on PAIRS, resuming OUT when it is complete on another pairs file (a stage
# before); each stage's /usr/bin/time in OUT.time.STAGE, the log appended to OUT.log.
evp() {
  local pairs=$1 out=$2; shift 2
  # done when OUT is complete and holds every pair of PAIRS (a later stage's superset included)
  if grep -q '"complete": true' "$out/results.json" 2>/dev/null && "$PY" -c '
import csv, json, sys
have = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"]}
sys.exit(0 if all((r["ref"], r["query"]) in have for r in csv.DictReader(open(sys.argv[2]))) else 1)' "$out/results.json" "$pairs"; then
    echo "have $out ($(basename "$pairs"))"; return; fi
  mkdir -p "$(dirname "$out")"
  echo "$(date -u +%T) $out ($(basename "$pairs"))"
  nice -n 10 /usr/bin/time -v -o "$out.time.$(basename "$pairs" .csv)" env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
    PYTHONPATH=$PWD "$PY" -m nerfels.cli eval "$@" --pairs "$pairs" --out "$out" >> "$out.log" 2>&1
}
# samepose NEW SAVED: the largest |dT| entry between two runs' poses over NEW's pairs (0.0 = the saved
# poses), and, for a nerfels run, the inversions NEW reused from its cache per pair
samepose() {
  "$PY" - "$1/results.json" "$2/results.json" <<'EOF'
import json, sys
import numpy as np
new, old = (json.load(open(a)) for a in sys.argv[1:3])
o = {(p["ref"], p["query"]): p for p in old["pairs"]}
d = [float(np.abs(np.array(p["T_query_ref"]) - np.array(o[(p["ref"], p["query"])]["T_query_ref"])).max())
     for p in new["pairs"] if p.get("T_query_ref") is not None]
reused = [p["extras"].get("inversion_reused") for p in new["pairs"]]
extra = (f"; inversions reused {reused} of {[p['extras'].get('n_selected') for p in new['pairs']]}"
         if any(r is not None for r in reused) else "")
print(f"{sys.argv[1]}: {len(d)} pairs, max |dT| {max(d):.3g} against {sys.argv[2]}{extra}")
EOF
}
cpus() { cat "$1".time* | awk -F': ' '/User time|System time/ {s += $2} END {printf "%.1f\n", s}'; }

timed() {
  local dir=$1 name=$2; shift 2
  nice -n 10 /usr/bin/time -v -o "$dir/$name.time" env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$@"
}

plants_run() {
  local dir=$1 file=$2 base
  base=$(basename "$file" .py)
  "$PY" scripts/plant_bug.py --check scripts/plants_*.py | tee "$dir/check.txt"
  timed "$dir" plants "$PY" scripts/plant_bug.py --batch "$file" | tee "$dir/plants-${base#plants_}.md"
}

fail_before() {
  local rev=$1 dir=$2 k=$3; shift 3
  rm -rf "$dir/before" && mkdir -p "$dir/before" && git archive "$rev" | tar -x -C "$dir/before"
  for f in "$@"; do mkdir -p "$dir/before/$(dirname "$f")" && cp "$f" "$dir/before/$f"; done
  (cd "$dir/before" && nice -n 10 env OMP_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" -m pytest -q -p no:cacheprovider \
     "$@" -k "$k" -rf 2>&1 | tail -40) | tee "$dir/before.txt" || true
}

# on_pairs_of SRC.json KEEP.json OUT.json: run SRC's results.json cut to the pairs KEEP's holds (a saved
# run compared on a cut run's own pairs), written to OUT.json (its folder created)
on_pairs_of() {
  "$PY" - "$1" "$2" "$3" <<'PYEOF'
import json, os, sys
d = json.load(open(sys.argv[1]))
keep = {(p["ref"], p["query"]) for p in json.load(open(sys.argv[2]))["pairs"]}
d["pairs"] = [p for p in d["pairs"] if (p["ref"], p["query"]) in keep]
os.makedirs(os.path.dirname(sys.argv[3]) or ".", exist_ok=True)
json.dump(d, open(sys.argv[3], "w"))
PYEOF
}
