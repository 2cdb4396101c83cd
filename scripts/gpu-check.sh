#!/usr/bin/env bash
# The CUDA path's check, for a machine with an NVIDIA GPU (docs/training.md, "On a GPU"):
# `clmarl info`, a 20k-step `--device cuda` run resumed onto the CPU for 10k more, and
# `bench learner` on the GPU beside the CPU. Under 8 minutes after set-up; nothing is
# downloaded here but what `make build` (scripts/setup.sh with its CUDA libraries)
# fetches on a fresh machine. Figures and logs go to $OUT (default: gpu-check/).
#   scripts/gpu-check.sh            # builds if needed
#   CLMARL=path/to/clmarl scripts/gpu-check.sh
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-gpu-check}
mkdir -p "$out"
log() { echo "== $*" | tee -a "$out/summary.txt"; }
step() { # step NAME SECONDS CMD...: one part, its output kept, its status said
  local name=$1 limit=$2; shift 2
  log "$name: $*"
  timeout "$limit" "$@" >"$out/$name.log" 2>&1
  local rc=$?
  tail -n 5 "$out/$name.log" | tee -a "$out/summary.txt"
  log "$name: exit $rc"
  return $rc
}
nvidia-smi -L 2>&1 | tee -a "$out/summary.txt" || log "nvidia-smi: no GPU listed; the CUDA steps will say why they cannot run"
bin=${CLMARL:-${CARGO_TARGET_DIR:-$HOME/.cache/clmarl/target}/release/clmarl}
if [ ! -x "$bin" ]; then
  step build 3000 env CLMARL_CUDA=1 make build || { log "no binary: the build failed (see $out/build.log)"; exit 1; }
fi
step info 60 "$bin" info
run="$out/run-3m"
rm -rf "$run"
step train-cuda 240 "$bin" train --map 3m --method qmix --steps 20000 --device cuda --headless --quiet \
  --no-rrd --run-dir "$run" --set test_interval=5000 --set test_nepisode=8
step resume-cpu 120 "$bin" train --resume "$run" --device cpu --headless --quiet --no-rrd --set t_max=30000
grep -h '"kind":"\(device\|resume\|timing\|end\)"' "$run/events.jsonl" >>"$out/summary.txt" 2>/dev/null
for device in cuda cpu; do
  step "bench-$device" 150 "$bin" bench learner --maps 3m,5m_vs_6m --methods qmix,qmix+cgrpa \
    --device "$device" --rounds 1 --steps 10 --run-steps 0
done
log "done: $out/summary.txt"
