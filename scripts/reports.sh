#!/usr/bin/env bash
# Regenerates every report in docs/results/ that comes from archived runs
# (results/runs/, `clmarl archive`), so that a new run or a new report column
# reaches all of them the same way:
#   scripts/reports.sh [CLMARL]     (default: the release binary in the cargo target dir)
# Reports whose runs were lost before the archive existed (3m-300k, quick-*,
# baselines-1m-qmix, baselines-3m) are kept as they are.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-${CARGO_TARGET_DIR:-${CLMARL_CACHE:-$HOME/.cache/clmarl}/target}/release/clmarl}
[[ -x $bin ]] || { echo "no clmarl binary at $bin: run 'make build' or pass its path" >&2; exit 2; }
runs=results/runs
out=docs/results
report() { "$bin" report "$@" > /dev/null; }

report $runs/curriculum-1m $runs/baselines-1m --out $out/curriculum-1m \
    --title "8m and 2s3z: the curricula at 1M env steps, with VDN, IQL and 8m QMIX seed 3 (the curricula under the first calibrated FlexDiff rule; QMIX seeds 1-2 on 8m and 1-3 on 2s3z: results/baselines-1m-qmix)"
report $runs/baselines-1m --out $out/baselines-1m-vdn \
    --title "VDN and IQL on 8m and 2s3z at level 7, 1M env steps (the archived baselines-1m runs, with 8m QMIX seed 3; QMIX seeds 1-2: results/baselines-1m-qmix)"
report $runs/curriculum-3m --out $out/curriculum-3m \
    --compare "cl-marl,qmix" --compare "qmix+flexdiff,qmix" --compare "qmix+cgrpa,qmix" \
    --title "qmix, qmix+flexdiff, qmix+cgrpa and cl-marl on 3m, 300k env steps, seeds 1-3"
report $runs/flexdiff-presets-3m $runs/curriculum-3m/3m/qmix $runs/curriculum-3m/3m/qmix+flexdiff \
    --out $out/flexdiff-presets-3m \
    --title "FlexDiff presets in training: qmix+flexdiff with the paper, reference-code and calibrated (curriculum-3m) presets on 3m, 300k env steps, seeds 1-3, with qmix"
report $runs/lambda-3m $runs/curriculum-3m/3m/qmix $runs/curriculum-3m/3m/qmix+flexdiff \
    --out $out/lambda-3m \
    --title "CGRPA lambda sweep (cl-marl) on 3m, 300k env steps, seeds 1-3, with qmix and qmix+flexdiff from curriculum-3m"
# The 2s3z curricula again under today's calibrated preset, beside the level-7 methods
# whose runs are archived (QMIX's 2s3z runs were lost: results/baselines-1m-qmix).
report $runs/curricula-2s3z-1m $runs/curriculum-1m/2s3z/qmix+cgrpa $runs/baselines-1m/2s3z \
    --out $out/curricula-2s3z-1m \
    --title "2s3z: qmix+flexdiff and cl-marl under the calibrated preset with the quick revert, with qmix+cgrpa, VDN and IQL at level 7; 1M env steps, seeds 1-3 (QMIX: results/baselines-1m-qmix)"
# QMIX seed 1 on 5m_vs_6m is the 2M run, cut at 1M like the others.
report $runs/5m_vs_6m-1m $runs/5m_vs_6m-qmix-2M --budget 1000000 --out $out/5m_vs_6m-1m \
    --compare "qmix+flexdiff,qmix" --compare "cl-marl,qmix" --compare "qmix+cgrpa,qmix" \
    --title "5m_vs_6m at 1M env steps (experiments/5m_vs_6m-1m.toml; QMIX seed 1: the 2M run cut at 1M)"
report $runs/5m_vs_6m-qmix-2M --out $out/5m_vs_6m-qmix-2M \
    --title "QMIX on 5m_vs_6m, 2M env steps, seed 1"
report $runs/cgrpa-screen --out $out/cgrpa-screen \
    --title "Can CGRPA change learning at all? QMIX, CGRPA's defaults and one knob at a time on 3m and 5m_vs_6m, 100k env steps (experiments/cgrpa-screen-*.toml)"
report $runs/cgrpa-1m-3m --out $out/cgrpa-1m-3m --compare "qmix+cgrpa [cgrpa.beta=0.1],qmix" \
    --title "CGRPA's one candidate from the screen (beta 0.1) against QMIX on 3m at 1M env steps, seeds 1-3 (experiments/cgrpa-screen-{base,3m-beta}.toml --full)"
report $runs/cgrpa-1m-5m $runs/5m_vs_6m-1m/5m_vs_6m/qmix $runs/5m_vs_6m-qmix-1m-more-seeds $runs/5m_vs_6m-qmix-2M \
    --budget 1000000 --out $out/cgrpa-1m-5m --compare "qmix+cgrpa [cgrpa.beta=0.1],qmix" \
    --title "CGRPA with beta 0.1 against QMIX on 5m_vs_6m at 1M env steps, seeds 1-5 each (CGRPA: experiments/cgrpa-screen-5m-beta.toml --full; QMIX seeds 1-3 from 5m_vs_6m-1m, seed 1 the 2M run cut at 1M, seeds 4-5 from 5m_vs_6m-qmix-1m-more-seeds)"
echo "reports regenerated under $out/"
