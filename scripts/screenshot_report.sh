#!/usr/bin/env bash
# Render a dbql report.html in headless Chromium: check that every image loaded and save a
# full-page screenshot. Usage: scripts/screenshot_report.sh REPORT_DIR [OUT.png]
# (Debian: apt-get install -y chromium). Exit 1 if an image is missing or broken.
set -euo pipefail
dir=${1:?usage: $0 REPORT_DIR [OUT.png]}
page=$(cd "$dir" && pwd)/report.html
shot=${2:-$dir/screenshot.png}
[[ -f $page ]] || { echo "no report.html in $dir" >&2; exit 2; }
browser=$(command -v chromium || command -v chromium-browser || command -v google-chrome || true)
[[ -n $browser ]] || { echo "chromium not found (apt-get install -y chromium)" >&2; exit 2; }
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
flags=(--headless --no-sandbox --disable-gpu --hide-scrollbars --user-data-dir="$profile")
# The page records its own checks on <body> once loaded, at a 1280 px wide window: every
# image loaded (data-image-check="ok N/N"), the claims and summary tables fit (data-lead-fits).
height=${SCREEN_HEIGHT:-6000}
dom=$("$browser" "${flags[@]}" --window-size=1280,800 --virtual-time-budget=15000 --dump-dom "file://$page" 2>/dev/null || true)
check=$(grep -o 'data-image-check="[^"]*"' <<<"$dom" || true)
fits=$(grep -o 'data-lead-fits="[^"]*"' <<<"$dom" || true)
"$browser" "${flags[@]}" --window-size=1280,"$height" --screenshot="$shot" "file://$page" 2>/dev/null
echo "$page: ${check:-no image check result}; ${fits:-no width check result}; screenshot: $shot"
[[ $check == data-image-check=\"ok* ]]
