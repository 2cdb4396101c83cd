#!/usr/bin/env bash
# Remake every screenshot in docs/img/ from the current build: the panel during a demo
# run, its replay tab, a sweep's overview and an attached panel, and the Rerun viewer on a
# training and on a battle recording, and its web viewer on a served run.
#
#   scripts/screenshots.sh            (after `make build`; needs xvfb, x11-apps, imagemagick)
#
# The panel (glow) is captured from the X screen; the viewer (wgpu through Mesa's
# lavapipe, whose X captures come out black under Xvfb) saves its own frame with
# `rerun --screenshot-to`. docs/img/one-window.png needs the embedded-viewer build and
# is made as docs/dashboard.md says.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${CLMARL_BIN:-${CARGO_TARGET_DIR:-$HOME/.cache/clmarl/target}/release/clmarl}"
VIEWER="$(ls "${CLMARL_CACHE:-$HOME/.cache/clmarl}"/venv/lib/python3.*/site-packages/rerun_sdk/rerun_cli/rerun | head -1)"
OUT=docs/img
SIZE=1600x1000
work="${CLMARL_SHOTS_WORK:-$(mktemp -d)}"

Xvfb :95 -screen 0 ${SIZE}x24 >/dev/null 2>&1 &
xvfb=$!
trap 'kill $xvfb 2>/dev/null || true; pkill -P $$ 2>/dev/null || true; [ -n "${CLMARL_SHOTS_WORK:-}" ] || rm -rf "$work"' EXIT
export DISPLAY=:95
sleep 2
shot() { xwd -root -silent | convert xwd:- "$1"; echo "wrote $1"; }

# The panel alone (no viewer beside it), 70 s into a demo run: FlexDiff has moved by then.
"$BIN" train --map 3m --method cl-marl --demo --no-viewer --run-dir "$work/demo" \
  >"$work/demo.log" 2>&1 &
train=$!
sleep 70
shot "$OUT/dashboard.png"
kill -INT $train; wait $train || true

# The replay tab on a recorded battle, scrubbed by nothing: its first frame.
CLMARL_RERUN=/nonexistent "$BIN" replay recordings/MMM2_battle.rrd >"$work/replay.log" 2>&1 &
replay=$!
sleep 6
shot "$OUT/replay.png"
kill $replay 2>/dev/null || echo "the replay window had exited: see $work/replay.log"; wait $replay 2>/dev/null || true

# A two-seed demo sweep, its overview and one run's attached panel.
cat >"$work/overview.toml" <<'TOML'
name = "overview"
maps = ["3m"]
methods = ["cl-marl"]
seeds = [1, 2]
steps = 300000
[set]
test_interval = 2000
test_nepisode = 8
"flexdiff.window" = 4
TOML
"$BIN" sweep "$work/overview.toml" --out "$work/sweep" --jobs 2 >"$work/sweep.log" 2>&1 &
sweep=$!
sleep 45
"$BIN" dashboard "$work/sweep" >"$work/overview.log" 2>&1 &
view=$!
sleep 8
shot "$OUT/sweep-overview.png"
kill $view 2>/dev/null || true; wait $view 2>/dev/null || true
"$BIN" dashboard "$work/sweep/3m/cl-marl/base/seed1" >"$work/attached.log" 2>&1 &
view=$!
sleep 10
shot "$OUT/attached.png"
kill $view 2>/dev/null || true; wait $view 2>/dev/null || true
kill -INT $sweep 2>/dev/null || true; wait $sweep 2>/dev/null || true

# The Rerun viewer with the project's layout, on the demo run and on a battle.
for pair in "$work/demo/recording.rrd:viewer-training.png" "recordings/3m_battle.rrd:viewer-battle.png"; do
  file="${pair%%:*}"; png="${pair##*:}"
  timeout 120 "$VIEWER" --screenshot-to "$OUT/$png" --window-size "$SIZE" "$file" \
    >"$work/viewer.log" 2>&1 || true
  [ -s "$OUT/$png" ] && echo "wrote $OUT/$png" || { echo "no viewer screenshot of $file:"; tail -5 "$work/viewer.log"; }
done

# Rerun's web viewer, served by a headless run (`--serve-web`), in headless Chromium
# (scripts/web-viewer-check.js; Chromium and playwright-core from scripts/setup.sh).
"$BIN" train --map 3m --method cl-marl --demo --headless --quiet --run-dir "$work/web" \
  --serve "127.0.0.1:9876" --serve-web 9090 --record-battles every >"$work/web.log" 2>&1 &
web=$!
sleep 60
NODE_PATH="${CLMARL_CACHE:-$HOME/.cache/clmarl}/node/node_modules" SHOT_AFTER_MS=20000 \
  SHOT_PAUSE=1 SHOT_PLOTS="920,130;1250,130;920,310;1250,310;1100,550" \
  node scripts/web-viewer-check.js "$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['web'])" "$work/web/serve.json")" \
  "$OUT/web-viewer.png" 90 || echo "no web viewer screenshot: see $work/web.log"
kill -INT $web 2>/dev/null || true; wait $web 2>/dev/null || true
