#!/usr/bin/env bash
# The headless browser of tests/test_webpage.py: Debian's chromium (apt) and the playwright module (pip).
# Installs only what is missing; playwright drives /usr/bin/chromium (its own browser download is never
# used: `playwright install` fetches from outside the package registries). Exits non-zero when it cannot.
set -euo pipefail
have_chromium() { command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; }
if ! have_chromium; then
  if [ "$(id -u)" != 0 ] && ! command -v sudo >/dev/null 2>&1; then
    echo "[browser_setup] chromium is missing and this user cannot apt-get install it" >&2; exit 1
  fi
  SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo sudo)
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends chromium
fi
if ! python -c "import playwright.sync_api" >/dev/null 2>&1; then
  python -m pip install -q "playwright>=1.40"
fi
echo "[browser_setup] $( (chromium --version || chromium-browser --version) 2>/dev/null | head -1); playwright $(python -c 'import importlib.metadata as m; print(m.version("playwright"))')"
