#!/usr/bin/env bash
# Copies the small, report-ready part of finished runs into the repository, so that runs
# made on one machine survive it and later reports can pool them with new ones:
#   scripts/archive-runs.sh [--with-policy] sweeps/curriculum-1m results/runs/curriculum-1m
# For every run directory under SRC (one with config.toml and metrics.jsonl) whose
# events.jsonl holds its `end` event, it copies config.toml, metrics.jsonl and
# events.jsonl to the same relative path under DEST (checkpoints and logs stay behind;
# a 1M-step run is ~100 KB). With --with-policy it also keeps the run's last checkpoint
# without its replay buffer (about 1 MB), so that `clmarl report DEST --levels 7-10`
# and `clmarl eval` work from the archive. Unfinished runs are listed and skipped.
# `clmarl report DEST` reads the archive like a sweep's output.
set -euo pipefail
with_policy=0
if [[ ${1:-} == --with-policy ]]; then
    with_policy=1
    shift
fi
if [[ $# -ne 2 ]]; then
    echo "usage: $0 [--with-policy] SRC DEST   (SRC: a run directory or any directory above runs)" >&2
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
    # Finished: its last event is `end` at its budget (config.toml's t_max). A run stopped
    # early (a signal, the panel's stop) also ends with `end`, at fewer env steps.
    if [[ -f $run/events.jsonl ]] && python3 - "$run" <<'PY'
import json, re, sys
run = sys.argv[1]
budget = re.search(r"^t_max = (\d+)", open(run + "/config.toml").read(), re.M)
lines = [l for l in open(run + "/events.jsonl") if l.strip()]
last = json.loads(lines[-1]) if lines else {}
done = budget and last.get("kind") == "end" and last.get("env_steps", 0) >= int(budget[1])
sys.exit(0 if done else 1)
PY
    then
        mkdir -p "$dest/$rel"
        cp "$run/config.toml" "$run/metrics.jsonl" "$run/events.jsonl" "$dest/$rel/"
        if ((with_policy)) && [[ -f $run/checkpoints/latest ]]; then
            name=$(tr -d '[:space:]' < "$run/checkpoints/latest")
            from=$run/checkpoints/$name
            to=$dest/$rel/checkpoints/$name
            mkdir -p "$to"
            cp "$from/model.safetensors" "$from/state.json" "$to/"
            # The manifest without the buffer it no longer holds (checksums unchanged).
            python3 - "$from/manifest.json" "$to/manifest.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
m["files"].pop("buffer.bin", None)
json.dump(m, open(sys.argv[2], "w"), indent=2)
PY
            printf '%s' "$name" > "$dest/$rel/checkpoints/latest"
        fi
        copied=$((copied + 1))
    else
        echo "not finished, skipped: $run" >&2
        skipped=$((skipped + 1))
    fi
done < <(find "$src" -name config.toml -print0 | sort -z)
echo "archived $copied run(s) into $dest ($skipped unfinished skipped)"
