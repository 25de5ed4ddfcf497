#!/usr/bin/env bash
# Install the built wheel (out/wheels/) into a fresh virtual environment
# outside the checkout and smoke-test the installed package (scripts/smoke_wheel.py).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
shopt -s nullglob
wheels=("$ROOT"/out/wheels/volspring-*.whl)
if [ ${#wheels[@]} -ne 1 ]; then
  echo "test_wheel: expected one wheel in out/wheels/, found ${#wheels[@]}: run make wheel" >&2
  exit 1
fi
WHEEL=${wheels[0]}
# the wheel must carry the viewer and three.js (no npm on the user's machine)
listing=$("${PYTHON:-python3}" -m zipfile -l "$WHEEL")
for f in volspring/apps/viewer/index.html volspring/apps/viewer/main.js volspring/apps/viewer/style.css \
         volspring/apps/viewer/node_modules/three/build/three.module.js \
         volspring/apps/viewer/node_modules/three/build/three.core.js \
         volspring/apps/viewer/node_modules/three/examples/jsm/controls/OrbitControls.js; do
  if ! grep -q "$f" <<<"$listing"; then
    echo "test_wheel: $(basename "$WHEEL") lacks $f: run python scripts/bundle_viewer.py before building" >&2
    exit 1
  fi
done
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"${PYTHON:-python3}" -m venv "$TMP/venv"
"$TMP/venv/bin/python" -m pip install -q --disable-pip-version-check "$WHEEL"
cd "$TMP"
"$TMP/venv/bin/python" -I "$ROOT/scripts/smoke_wheel.py"
