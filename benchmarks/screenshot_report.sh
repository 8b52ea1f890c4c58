#!/usr/bin/env bash
# Render an HTML report in headless Chromium and save a PNG screenshot, to look at it.
# Usage: benchmarks/screenshot_report.sh report.html shot.png [WIDTH,HEIGHT]
set -euo pipefail
html=$(realpath "$1"); shot=$2; size=${3:-1400,2000}
exe=$(command -v chromium || command -v chromium-browser) || { echo "chromium is not installed (apt-get install -y chromium)" >&2; exit 1; }
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
timeout 120 "$exe" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
  --disable-component-update --disable-sync --user-data-dir="$profile" --screenshot="$(realpath -m "$shot")" \
  --window-size="$size" "file://$html" >/dev/null 2>&1
echo "wrote $shot"
