#!/usr/bin/env bash
# Training throughput with the dashboard open against headless, on one map and budget:
# the same seeded run three times (headless; dashboard; dashboard + Rerun viewer) under
# a display (Xvfb :99 is started when DISPLAY is unset), each for STEPS env steps.
# Prints env steps/s of each and the ratios. Needs xvfb and Mesa (apt-get install xvfb
# libgl1-mesa-dri). Usage: scripts/dashboard-throughput.sh [STEPS] [MAP]
set -euo pipefail
steps=${1:-30000}
map=${2:-3m}
bin=${CLMARL:-target/release/clmarl}
work=$(mktemp -d)
if [ -z "${DISPLAY:-}" ]; then
    Xvfb :99 -screen 0 1280x800x24 >/dev/null 2>&1 &
    xvfb=$!
    trap 'kill $xvfb 2>/dev/null || true' EXIT
    export DISPLAY=:99
    sleep 2
fi
rate() { # the last metrics row's env steps over its wall time
    python3 -c "import json,sys; r=[json.loads(l) for l in open(sys.argv[1])][-1]; print(r['env_steps']/r['wall_time_s'])" "$1/metrics.jsonl"
}
run_window() { # start a windowed run, wait for its end event, close it
    local dir=$1; shift
    "$bin" train --map "$map" --method qmix --steps "$steps" --seed 1 --quiet --no-rrd --ui-fps "${UI_FPS:-4}" --run-dir "$dir" "$@" >/dev/null 2>&1 &
    local pid=$!
    until grep -q '"kind":"end"' "$dir/events.jsonl" 2>/dev/null; do sleep 1; done
    kill -TERM $pid 2>/dev/null || true
    wait $pid 2>/dev/null || true
}
"$bin" train --map "$map" --method qmix --steps "$steps" --seed 1 --quiet --no-rrd --headless --run-dir "$work/headless" >/dev/null
run_window "$work/dashboard" --no-viewer
run_window "$work/viewer"
h=$(rate "$work/headless"); d=$(rate "$work/dashboard"); v=$(rate "$work/viewer")
python3 - "$h" "$d" "$v" <<'PY'
import sys
h, d, v = map(float, sys.argv[1:])
print(f"headless             {h:8.0f} env steps/s")
print(f"dashboard            {d:8.0f} env steps/s  ({d / h:.3f} of headless)")
print(f"dashboard + viewer   {v:8.0f} env steps/s  ({v / h:.3f} of headless)")
PY
rm -rf "$work"
