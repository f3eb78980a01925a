#!/usr/bin/env bash
# `nerfels demo --headless` from the built wheel, installed outside the checkout
# (`make wheel-demo`).  Usage: scripts/wheel_demo.sh PYTHON DIST_DIR
# The wheel goes into a fresh folder put first on PYTHONPATH (dependencies: PYTHON's
# environment; torch is never downloaded: --no-deps), the demo runs with its working
# folder in /tmp, and the script checks that nerfels was imported from that folder.
set -euo pipefail
PY=$(cd "$(dirname "$1")" && pwd)/$(basename "$1")  # absolute, links kept: a venv's python is a link
DIST=$(realpath "$2")
WHEEL=$(ls -t "$DIST"/nerfels-*.whl | head -1)
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"$PY" -m pip install -q --no-deps --no-index --target "$TMP/site" "$WHEEL"
cd "$TMP"
export PYTHONPATH="$TMP/site"
where=$("$PY" -c "import nerfels; print(nerfels.__file__)")
case "$where" in
  "$TMP/site/"*) echo "nerfels imported from the installed wheel: $where" ;;
  *) echo "error: nerfels was imported from $where, not from the wheel in $TMP/site" >&2; exit 1 ;;
esac
# the console script the wheel installs (its shebang is PYTHON)
"$TMP/site/bin/nerfels" demo --headless --out "$TMP/demo" --quiet
test -s "$TMP/demo/demo.rrd" && test -s "$TMP/demo/demo.json"
echo "wheel demo ok: $WHEEL"
