#!/usr/bin/env bash
# TensorBoard's scalars of a 3-seed multirun (DSMC of every checkpoint during training), rendered by headless Chromium (docs/tracking.md):
#   scripts/screenshot_tensorboard.sh [OUT.png]    (default docs/img/tensorboard.png)
# Trains `dbql run -m env=cdrive2 agent=dbql seed=1,2,3 logger=[csv,tensorboard]` in a
# temporary directory, serves it with `tensorboard --logdir` on 127.0.0.1 and takes the
# screenshot (Debian: apt-get install -y chromium). Needs DBQL_MODEL_PATH as for `dbql run`.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=$(realpath -m "${1:-$root/docs/img/tensorboard.png}")
bin=${VENV:-$root/.venv}/bin
browser=$(command -v chromium || command -v chromium-browser || true)
[[ -n $browser ]] || { echo "chromium not found (apt-get install -y chromium)" >&2; exit 2; }
work=$(mktemp -d)
profile=$(mktemp -d)
port=$("$bin/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
cleanup() { [[ -n ${tb:-} ]] && kill "$tb" 2>/dev/null; rm -rf "$work" "$profile"; }
trap cleanup EXIT
cd "$work"
"$bin/dbql" run -m env=cdrive2 agent=dbql seed=1,2,3 'logger=[csv,tensorboard]' \
    train.episodes="${EPISODES:-3000}" train.checkpoint_every_episodes=250 \
    dsmc.every_checkpoint=true dsmc.method=exact dsmc.horizons=[100] hydra.sweep.dir=multirun >/dev/null
"$bin/tensorboard" --logdir multirun --host 127.0.0.1 --port "$port" >tensorboard.log 2>&1 &
tb=$!
for _ in $(seq 60); do curl -fs "http://127.0.0.1:$port/" >/dev/null && break; sleep 1; done
# The time-series page, filtered to the returns (train/return, train/sma100_return) and the
# checkpoints' exact GRP within 100 steps (dsmc/grp/exact/h100) of the three runs;
# forceSVG: TensorBoard draws its lines with WebGL, which headless Chromium lacks.
url="http://127.0.0.1:$port/?forceSVG=true&tagFilter=train%2F(sma100_)%3Freturn%24%7Cgrp#timeseries"
"$browser" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --hide-scrollbars --user-data-dir="$profile" --window-size=1280,1000 \
    --virtual-time-budget=20000 --screenshot="$out" "$url" 2>/dev/null
echo "screenshot: $out ($(du -k "$out" | cut -f1) KB)"
