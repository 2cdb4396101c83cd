#!/usr/bin/env bash
# The memory of a resumed run against its replay buffer's size: trains MAP with a small
# buffer, resumes it to twice the steps (the buffer turns over more than once after the
# resume) and prints the buffer's bytes beside the process's memory before and after.
# A resumed run should hold its buffer once; one that read its buffer on another thread
# than the one that trains held it twice (docs/training.md, "Memory").
#
#   scripts/resume-memory.sh [BIN] [MAP] [STEPS] [BUFFER_EPISODES]
#   (defaults: target/release/clmarl, 27m_vs_30m, 20000, 500)
set -euo pipefail
bin=${1:-${CARGO_TARGET_DIR:-$HOME/.cache/clmarl/target}/release/clmarl}
map=${2:-27m_vs_30m}
steps=${3:-20000}
episodes=${4:-500}
dir=$(mktemp -d /tmp/resume-memory.XXXXXX)
trap 'rm -rf "$dir"' EXIT

# Runs the command in the background, samples its VmRSS every 2 s, prints the peak and
# the last sample in MB.
rss_of() {
  "$@" >"$dir/out" 2>&1 &
  local pid=$! peak=0 last=0 r
  while kill -0 "$pid" 2>/dev/null; do
    r=$(awk '/VmRSS/{print $2}' "/proc/$pid/status" 2>/dev/null || echo 0)
    [[ -n $r && $r -gt 0 ]] && last=$r && ((r > peak)) && peak=$r
    sleep 2
  done
  wait "$pid" || { cat "$dir/out"; exit 1; }
  echo "$((peak / 1024)) $((last / 1024))"
}

common=(--threads 1 --interop-threads 1)
read -r first_peak first_last < <(rss_of "$bin" "${common[@]}" train --map "$map" --method qmix \
  --steps "$steps" --seed 1 --preset pymarl --run-dir "$dir/run" --headless --quiet \
  --set buffer_size="$episodes" --set batch_size=8 --set save_every_cycles=1000)
buffer_mb=$(du -sm "$dir/run/checkpoints/buffer" | cut -f1)
read -r resumed_peak resumed_last < <(rss_of "$bin" "${common[@]}" train --resume "$dir/run" \
  --set t_max=$((steps * 5 / 2)) --headless --quiet)

echo "$("$bin" info 2>/dev/null | grep -m1 -i 'cpu' || true)"
echo "map $map, buffer of $episodes episodes, $steps env steps then resumed to $((steps * 5 / 2)) ($bin)"
echo "buffer on disk (segments, the episodes of every checkpoint): $buffer_mb MB"
echo "first part:   peak $first_peak MB, at its end $first_last MB"
echo "resumed part: peak $resumed_peak MB, at its end $resumed_last MB"
echo "resumed end over first end: $((resumed_last - first_last)) MB (one buffer more would read about +$buffer_mb)"
