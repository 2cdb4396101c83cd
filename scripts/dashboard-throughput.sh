#!/usr/bin/env bash
# Training throughput with the dashboard open against headless, on one map and budget:
# the same seeded run in three modes (headless; dashboard; dashboard + Rerun viewer)
# under a display (Xvfb :99 is started when DISPLAY is unset), each for STEPS env steps
# (at least 30000: the rate is taken after the first 10000), REPS times; UI_FPS sets
# --ui-fps (default: the dashboard's own choice). The modes are interleaved and their order rotates from one repetition to
# the next, so that this VM's slow drift in speed falls on all three alike; each windowed
# run is compared with the headless run of its own repetition. Prints every run's env
# steps/s, the paired ratios and their medians. MODES (default "headless dashboard
# viewer") may add dashboard-nice0 and viewer-nice0: the same at the trainer's own
# priority (--ui-nice 0). Needs xvfb and Mesa (apt-get install xvfb libgl1-mesa-dri).
# Usage: scripts/dashboard-throughput.sh [STEPS] [MAP] [REPS]
set -euo pipefail
steps=${1:-40000}
map=${2:-3m}
reps=${3:-1}
bin=${CLMARL:-target/release/clmarl}
work=$(mktemp -d)
source "$(dirname "$0")/xvfb-display.sh"
rate() { # steady state: env steps over wall time from the first evaluation after 0 to the
    # last, leaving out start-up (window, viewer, shader compilation) and the first
    # cycle, which has no gradient steps until the buffer holds a batch
    python3 -c "import json,sys; r=[json.loads(l) for l in open(sys.argv[1])]; a,b=r[1],r[-1]; print((b['env_steps']-a['env_steps'])/(b['wall_time_s']-a['wall_time_s']))" "$1/metrics.jsonl"
}
run_headless() {
    "$bin" train --map "$map" --method qmix --steps "$steps" --seed 1 --quiet --no-rrd --headless --run-dir "$1" >/dev/null
}
run_window() { # start a windowed run, wait for its end event, close it
    local dir=$1; shift
    "$bin" train --map "$map" --method qmix --steps "$steps" --seed 1 --quiet --no-rrd ${UI_FPS:+--ui-fps "$UI_FPS"} --run-dir "$dir" "$@" >/dev/null 2>&1 &
    local pid=$!
    until grep -q '"kind":"end"' "$dir/events.jsonl" 2>/dev/null; do sleep 1; done
    kill -TERM $pid 2>/dev/null || true
    wait $pid 2>/dev/null || true
}
run_mode() { # MODE REP
    case $1 in
        headless) run_headless "$work/$2-headless" ;;
        dashboard) run_window "$work/$2-$1" --no-viewer ;;
        viewer) run_window "$work/$2-$1" ;;
        dashboard-nice0) run_window "$work/$2-$1" --no-viewer --ui-nice 0 ;;
        viewer-nice0) run_window "$work/$2-$1" --ui-nice 0 ;;
        *) echo "unknown mode $1" >&2; exit 2 ;;
    esac
}
read -r -a modes <<< "${MODES:-headless dashboard viewer}"
nm=${#modes[@]}
results=()
for ((r = 0; r < reps; r++)); do
    for ((k = 0; k < nm; k++)); do
        mode=${modes[$(((r + k) % nm))]}
        run_mode "$mode" "$r"
        results+=("$r $mode $(rate "$work/$r-$mode")")
    done
done
RESULTS=$(printf '%s\n' "${results[@]}") python3 - <<'PY'
import os, statistics
rows = [l.split() for l in os.environ["RESULTS"].splitlines() if l.strip()]
by, order, modes = {}, {}, []
for rep, mode, rate in rows:
    by.setdefault(int(rep), {})[mode] = float(rate)
    order.setdefault(int(rep), []).append(mode)
    if mode not in modes:
        modes.append(mode)
others = [m for m in modes if m != "headless"]
print("env steps/s (ratio to the same repetition's headless run)")
print("rep  " + "  ".join(f"{m:>22s}" for m in ["headless"] + others) + "   order")
ratios = {m: [] for m in others}
for rep in sorted(by):
    m = by[rep]
    cells = [f"{m['headless']:22.0f}"]
    for o in others:
        ratios[o].append(m[o] / m["headless"])
        cells.append(f"{m[o]:14.0f} ({m[o] / m['headless']:.3f})")
    print(f"{rep:3d}  " + "  ".join(cells) + "   " + ", ".join(order[rep]))
for o in others:
    r = ratios[o]
    sd = f" +- {statistics.stdev(r):.3f}" if len(r) > 1 else ""
    print(f"{o}: median {statistics.median(r):.3f}, mean {statistics.mean(r):.3f}{sd} of headless, {sum(x >= 0.95 for x in r)}/{len(r)} repetitions at >= 0.95")
PY
rm -rf "$work"
