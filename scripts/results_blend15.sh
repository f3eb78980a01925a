#!/usr/bin/env bash
# docs/results.md §3.68: how near the truth any blend of PnP's pose and the photometric term's end
# (photometric only, started at PnP) would be, on session 14's saved runs (§3.57, §3.58).
#   bash scripts/results_blend15.sh            # the tables, into runs/blend/*.md
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/main/.venv/bin/python}
H=../shared/data/hololens-000
S=${S14:-/work/runs14-saved}
B=${BASE:-/work/runs9/base}
mkdir -p runs/blend
"$PY" scripts/blend_ends.py $H $B/H150-pnp/results.json $S/nsel150/n150/pnp24/results.json \
  --json runs/blend/h150-n24.json | tee runs/blend/h150-n24.md
for r in n6-pnp n12-pnp n24-pnp n24-s4c-pnp; do
  "$PY" scripts/blend_ends.py $H $B/H-pnp/results.json $S/nsel22/n22/$r/results.json \
    --json runs/blend/h22-$r.json | tee runs/blend/h22-$r.md
done
