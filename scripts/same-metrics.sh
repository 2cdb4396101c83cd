#!/usr/bin/env bash
# A refactor changes no numbers: the same short runs with two builds, compared cycle by
# cycle (every field of metrics.jsonl but the wall-clock ones must be equal, bit for bit).
#   scripts/same-metrics.sh OLD_CLMARL NEW_CLMARL [METHODS]
# e.g. build the old commit into a copy first: git worktree add /tmp/old HEAD~3 &&
# (cd /tmp/old && cargo build --release) && scripts/same-metrics.sh /tmp/old/target/release/clmarl target/release/clmarl
# Both builds must run on the same machine (the SIMD path changes the last bits).
set -euo pipefail
old=${1:?usage: same-metrics.sh OLD_CLMARL NEW_CLMARL [METHODS]}
new=${2:?usage: same-metrics.sh OLD_CLMARL NEW_CLMARL [METHODS]}
methods=${3:-qmix vdn iql qmix+cgrpa qmix+flexdiff}
# Extra train options for both sides, e.g. EXTRA="--set fused_kernels=false" for libtorch's path.
read -r -a extra <<< "${EXTRA:-}"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
status=0
for m in $methods; do
  for side in old new; do
    bin=$old; [[ $side == new ]] && bin=$new
    "$bin" train --headless --quiet --map 3m --method "$m" --steps 3000 --seed 3 \
      --run-dir "$work/$side-$m" --set test_interval=1000 --set test_nepisode=4 --no-rrd "${extra[@]}" >/dev/null 2>&1
  done
  python3 - "$work/old-$m/metrics.jsonl" "$work/new-$m/metrics.jsonl" "$m" <<'PY' || status=1
import json, sys
def cycles(path):
    rows = [json.loads(l) for l in open(path)]
    for r in rows:
        r.pop("wall_time_s", None); r.pop("steps_per_second", None)
    return rows
a, b, m = cycles(sys.argv[1]), cycles(sys.argv[2]), sys.argv[3]
if a == b:
    print(f"{m}: the same {len(a)} cycles")
else:
    bad = next(i for i, (x, y) in enumerate(zip(a, b)) if x != y) if len(a) == len(b) else min(len(a), len(b))
    print(f"{m}: differs from cycle {bad}")
    sys.exit(1)
PY
done
exit $status
