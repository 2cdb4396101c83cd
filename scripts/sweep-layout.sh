#!/bin/bash
# Env steps per hour on a 2-core machine, measured in one go: one run with two learner
# threads, then two runs of one learner thread each at once (5m_vs_6m QMIX, 300k env
# steps, seeds 1 and 2). docs/training.md ("learner_threads") reports it.
B=${CLMARL:-${CARGO_TARGET_DIR:-$HOME/.cache/clmarl/target}/release/clmarl}
out=${OUT:-/tmp/sweep-layout}; rm -rf $out; mkdir -p $out
run() { # dir seed threads
  $B --threads 1 --interop-threads 1 train --map 5m_vs_6m --method qmix --steps 300000 --seed $2 \
    --run-dir $out/$1 --headless --quiet --no-rrd --set learner_threads=$3 >$out/$1.log 2>&1
}
t0=$(date +%s.%N); run one-2threads 1 2; t1=$(date +%s.%N)
run pair-a 1 1 & run pair-b 2 1 & wait; t2=$(date +%s.%N)
python3 - "$t0" "$t1" "$t2" <<'PY'
import sys
t0,t1,t2=map(float,sys.argv[1:])
one=300000/(t1-t0); pair=600000/(t2-t1)
print(f"one run, 2 learner threads: {t1-t0:.0f} s, {one*3600/1e6:.2f}M env steps/h")
print(f"two runs, 1 learner thread each: {t2-t1:.0f} s, {pair*3600/1e6:.2f}M env steps/h ({pair/one:.2f}x)")
PY
