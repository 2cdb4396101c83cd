#!/usr/bin/env bash
# Copies the small, report-ready part of finished runs into the repository, so that runs
# made on one machine survive it and later reports can pool them with new ones:
#   scripts/archive-runs.sh sweeps/curriculum-1m results/runs/curriculum-1m
# For every run directory under SRC (one with config.toml and metrics.jsonl) whose
# events.jsonl holds its `end` event, it copies config.toml, metrics.jsonl and
# events.jsonl to the same relative path under DEST (checkpoints and logs stay behind;
# a 1M-step run is ~100 KB). Unfinished runs are listed and skipped. `clmarl report DEST`
# reads the archive like a sweep's output.
set -euo pipefail
if [[ $# -ne 2 ]]; then
    echo "usage: $0 SRC DEST   (SRC: a run directory or any directory above runs)" >&2
    exit 2
fi
src=${1%/}
dest=${2%/}
[[ -d $src ]] || { echo "$src is not a directory" >&2; exit 2; }
copied=0
skipped=0
while IFS= read -r -d '' cfg; do
    run=$(dirname "$cfg")
    case $run in *.incomplete-*|*/checkpoints*|*/logs*) continue ;; esac
    [[ -f $run/metrics.jsonl ]] || continue
    rel=${run#"$src"}
    rel=${rel#/}
    # Finished: an `end` event that does not follow an interrupt (an interrupted run also
    # ends with `end`, right after its "interrupted: checkpointing" stop).
    if [[ -f $run/events.jsonl ]] && tail -n 1 "$run/events.jsonl" | grep -q '"kind":"end"' \
        && ! tail -n 2 "$run/events.jsonl" | grep -q '"kind":"stop","message":"interrupted'; then
        mkdir -p "$dest/$rel"
        cp "$run/config.toml" "$run/metrics.jsonl" "$run/events.jsonl" "$dest/$rel/"
        copied=$((copied + 1))
    else
        echo "not finished, skipped: $run" >&2
        skipped=$((skipped + 1))
    fi
done < <(find "$src" -name config.toml -print0 | sort -z)
echo "archived $copied run(s) into $dest ($skipped unfinished skipped)"
