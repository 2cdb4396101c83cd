#!/bin/bash
# Env steps per hour on a 2-core machine, measured in one go: one run with two learner
# threads, then two runs of one learner thread each at once (QMIX, seeds 1 and 2; MAP and
# STEPS default to 5m_vs_6m and 300k env steps). docs/training.md ("learner_threads")
# reports it.
B=${CLMARL:-${CARGO_TARGET_DIR:-$HOME/.cache/clmarl/target}/release/clmarl}
MAP=${MAP:-5m_vs_6m}; STEPS=${STEPS:-300000}
out=${OUT:-/tmp/sweep-layout}; rm -rf $out; mkdir -p $out
run() { # dir seed threads
  $B --threads 1 --interop-threads 1 train --map $MAP --method qmix --steps $STEPS --seed $2 \
    --run-dir $out/$1 --headless --quiet --no-rrd --set learner_threads=$3 >$out/$1.log 2>&1
}
t0=$(date +%s.%N); run one-2threads 1 2; t1=$(date +%s.%N)
run pair-a 1 1 & run pair-b 2 1 & wait; t2=$(date +%s.%N)
python3 - "$t0" "$t1" "$t2" "$STEPS" "$out" <<'PY'
import json, sys
t0,t1,t2,steps=map(float,sys.argv[1:5])
for run in ("one-2threads", "pair-a", "pair-b"):
    last = json.loads(open(f"{sys.argv[5]}/{run}/metrics.jsonl").read().splitlines()[-1])
    ms = 1000 * last["wall_time_s"] / max(last["updates"], 1)
    print(f"{run}: {last['env_steps']} env steps, {last['episodes']} episodes, "
          f"{last['updates']} updates, {ms:.1f} ms of wall time per update")
one=steps/(t1-t0); pair=2*steps/(t2-t1)
print(f"one run, 2 learner threads: {t1-t0:.0f} s, {one*3600/1e6:.2f}M env steps/h")
print(f"two runs, 1 learner thread each: {t2-t1:.0f} s, {pair*3600/1e6:.2f}M env steps/h ({pair/one:.2f}x)")
PY
