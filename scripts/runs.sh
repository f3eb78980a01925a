# scripts/runs.sh: the one `nerfels eval` runner the results_*.sh scripts source
# (`source "$(dirname "$0")/runs.sh"`), so each script holds only its runs.
#
#   ev OUT ARGS...   `nerfels eval ARGS --out OUT`, skipped when OUT/results.json is already
#                    complete; one thread, `nice -n 10`, the log in OUT.log and `/usr/bin/time -v`
#                    (CPU seconds: user + system) in OUT.time.
#   cpu OUT          the CPU seconds of OUT's run, from OUT.time.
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
