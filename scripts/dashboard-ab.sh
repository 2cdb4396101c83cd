#!/usr/bin/env bash
# What drawing the dashboard costs the trainer, inside one run: `clmarl train --ui-ab-secs
# PERIOD` alternates PERIOD seconds of drawing and of not drawing after a 15 s warm-up and
# prints the trainer's env steps/s in each (each drawing stretch against the idle ones on
# both sides, so that this VM's slow drift cancels; the Rerun viewer the run started is
# stopped with SIGSTOP through the idle stretches too). Also prints the CPU seconds of the
# run's threads and of the Rerun viewer (if started) over the run. Under Xvfb :99 when
# DISPLAY is unset. Usage: scripts/dashboard-ab.sh [SECONDS] [MAP] [PERIOD] [EXTRA FLAGS...]
set -euo pipefail
secs=${1:-420}
map=${2:-3m}
period=${3:-10}
shift $(($# < 3 ? $# : 3))
bin=${CLMARL:-target/release/clmarl}
work=$(mktemp -d)
source "$(dirname "$0")/xvfb-display.sh"
"$bin" train --map "$map" --method qmix --steps 100000000 --seed 1 --quiet --no-rrd \
    --ui-ab-secs "$period" --run-dir "$work/run" "$@" 2>"$work/stderr" &
pid=$!
sleep "$secs"
# CPU seconds per thread name (clock ticks / 100), then of any viewer we started.
for t in /proc/$pid/task/*; do
    echo "$(cat "$t/comm" 2>/dev/null) $(awk '{print $14 + $15}' "$t/stat" 2>/dev/null)"
done | awk '$2 != "" {a[$1] += $2} END {for (k in a) printf "cpu  %-16s %7.1f s\n", k, a[k] / 100}'
awk '{printf "cpu  %-16s %7.1f s (all its threads, ended ones too)\n", "process", ($14 + $15) / 100}' "/proc/$pid/stat"
for v in $(pgrep -P "$pid" || true); do
    awk '{printf "cpu  %-16s %7.1f s (child process)\n", "viewer", ($14 + $15) / 100}' "/proc/$v/stat"
done
echo "wall $secs s"
kill -TERM $pid
wait $pid || true
grep "ui a/b" "$work/stderr" || { echo "no a/b summary; stderr:"; cat "$work/stderr"; }
rm -rf "$work"
