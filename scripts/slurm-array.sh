#!/usr/bin/env bash
# One run of an experiment per task of a Slurm job array (any batch scheduler that sets
# an index works the same way: pass it to `clmarl sweep --index`).
#
#   N=$(clmarl sweep experiments/main.toml --list | wc -l)
#   sbatch --array=0-$((N - 1)) scripts/slurm-array.sh experiments/main.toml sweeps/main
#   clmarl report sweeps/main --out reports/main        # when the array is done
#
# Arguments after OUT_DIR go to `clmarl sweep` (e.g. --full for the paper's budgets:
# list the plan with --full too; --serve 0.0.0.0:9876 to serve task INDEX's Rerun stream
# on port 9876 + INDEX of its node, the URL in its RUN_DIR/serve.json).
#
# Resubmitting the same array skips finished runs and resumes interrupted ones from
# their checkpoints. Every run is its own process and run directory: no shared state.
#SBATCH --job-name=clmarl
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=24:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
experiment=${1:?usage: slurm-array.sh EXPERIMENT.toml [OUT_DIR [SWEEP_ARGS...]]}
out=${2:-sweeps/$(basename "$experiment" .toml)}
shift $(( $# < 2 ? $# : 2 ))
index=${SLURM_ARRAY_TASK_ID:?SLURM_ARRAY_TASK_ID is not set (run this through sbatch --array)}
exec "${CLMARL:-clmarl}" sweep "$experiment" --out "$out" --index "$index" --jobs 1 "$@"
