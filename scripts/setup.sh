#!/usr/bin/env bash
# Sets up everything the tests and the demo need, from a fresh clone:
# a virtual environment with the package built in release mode, the web
# viewer's npm packages, and (as root) Debian's chromium and MinGW-w64.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q maturin
.venv/bin/python -m pip install -q -e '.[dev]' 2>&1 | grep -v -i "warning" || true
# `pip install -e` builds the extension through maturin (release profile).
.venv/bin/python -c "import volspring._core" 
if [ "${VOLSPRING_SKIP_WEB:-0}" != "1" ]; then
  if [ -f web/package.json ]; then
    (cd web && npm install --no-audit --no-fund --silent)
    # the copy of the viewer that wheels carry (git-ignored, generated)
    .venv/bin/python scripts/bundle_viewer.py >/dev/null
  fi
fi
# Debian packages the tests use, one apt-get for those missing (as root):
# chromium for the browser tests, MinGW-w64 to build the haptic header's
# Windows (Winsock) branch.
missing=()
if [ "${VOLSPRING_SKIP_BROWSER:-0}" != "1" ] && ! command -v chromium >/dev/null 2>&1; then
  missing+=(chromium)
fi
if [ "${VOLSPRING_SKIP_MINGW:-0}" != "1" ] && ! command -v x86_64-w64-mingw32-gcc >/dev/null 2>&1; then
  missing+=(gcc-mingw-w64-x86-64)
fi
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = "0" ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "note: ${missing[*]} not installed and we are not root; the tests that need them will be skipped." >&2
  fi
fi
