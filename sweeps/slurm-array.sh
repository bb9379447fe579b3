#!/bin/bash
# One ridesweep sweep over a Slurm job array: array task K of N computes shard
# K/N (a contiguous range of whole chunks) into OUT/shards/K, and a job that
# waits for the whole array merges the shards into OUT: the points, maps and
# summary.json a single run writes (byte for byte, summary.json's timing keys
# elapsed_s, points_per_s and adapter aside).
#
# Submit both with one command (outside a job, the script submits itself):
#
#   sweeps/slurm-array.sh sweeps/active-monte-carlo.toml 8 [OUT]
#
# or by hand:
#
#   jid=$(sbatch --parsable --array=1-8 sweeps/slurm-array.sh sweeps/active-monte-carlo.toml 8 out/mc)
#   sbatch --dependency=afterok:$jid --wrap "ridesweep merge out/mc/shards/* --out out/mc"
#
# A task that is preempted, requeued or killed resumes from its checkpoint
# (`--resume` starts afresh when there is none, so one command serves both).
# Keep the sweep file and its vehicle file unchanged until the merge: a shard of
# a changed plan is refused at resume and at merge. OUT must be on a file
# system every node sees. BACKEND (gpu | cpu) and PRECISION (f32 | f64) must be
# the same for every shard; RIDESWEEP names the binary.
#
#SBATCH --job-name=ridesweep
#SBATCH --gpus-per-task=1
#SBATCH --cpus-per-task=4
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --output=ridesweep-%A_%a.log
set -euo pipefail

SWEEP=${1:?usage: slurm-array.sh SWEEP_FILE N [OUT_DIR]}
N=${2:?usage: slurm-array.sh SWEEP_FILE N [OUT_DIR]}
OUT=${3:-out/$(basename "$SWEEP" .toml)}
BACKEND=${BACKEND:-gpu}
PRECISION=${PRECISION:-f64}
RIDESWEEP=${RIDESWEEP:-ridesweep}

if [ -z "${SLURM_ARRAY_TASK_ID:-}" ]; then
    # Not inside the array: submit the N shards, then the merge after them.
    jid=$(sbatch --parsable --array="1-$N" --export=ALL "$0" "$SWEEP" "$N" "$OUT")
    sbatch --dependency="afterok:${jid%%;*}" --job-name=ridesweep-merge \
        --time=01:00:00 --cpus-per-task=4 --output=ridesweep-%j-merge.log \
        --wrap="$RIDESWEEP merge $OUT/shards/* --out $OUT"
    echo "submitted shards 1..$N as job $jid and their merge into $OUT"
    exit 0
fi

# Inside the array (--array=1-N): this task is shard K of N.
K=$SLURM_ARRAY_TASK_ID
"$RIDESWEEP" sweep "$SWEEP" \
    --shard "$K/$N" \
    --out "$OUT/shards/$K" \
    --backend "$BACKEND" --precision "$PRECISION" \
    --resume
