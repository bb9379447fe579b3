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
# Optional environment of the submitting command:
#   RIDESWEEP_SBATCH_OPTS  extra sbatch options for the array and the merge,
#                          e.g. "--partition=gpu --account=proj". They follow
#                          the #SBATCH lines and the merge's own options, so
#                          they win: "--gpus-per-task=0" runs on nodes without
#                          GPUs (with BACKEND=cpu), "--cpus-per-task=1" on
#                          small nodes (as tests/slurm/cluster-test.sh does).
#   TASKS                  the array tasks to submit (an sbatch --array list,
#                          default 1-N), e.g. TASKS=3 resubmits a cancelled
#                          shard 3, which resumes, and the merge after it.
#   CHUNK_POINTS           points per chunk (sweep --chunk-points), the unit of
#                          checkpoints and shards; default: ridesweep's. Keep
#                          it the same for every shard and resubmission.
#
# (--gpus-per-task needs a task count: without --ntasks Slurm refuses the job.)
#SBATCH --job-name=ridesweep
#SBATCH --ntasks=1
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
TASKS=${TASKS:-1-$N}
# Word-split on purpose: a list of options.
read -r -a SBATCH_OPTS <<<"${RIDESWEEP_SBATCH_OPTS:-}"
CHUNK=()
if [ -n "${CHUNK_POINTS:-}" ]; then
    CHUNK=(--chunk-points "$CHUNK_POINTS")
fi

if [ -z "${SLURM_ARRAY_TASK_ID:-}" ]; then
    # Not inside the array: submit the shards, then the merge after them.
    jid=$(sbatch --parsable --array="$TASKS" --export=ALL "${SBATCH_OPTS[@]}" \
        "$0" "$SWEEP" "$N" "$OUT")
    jid=${jid%%;*}
    mid=$(sbatch --parsable --dependency="afterok:$jid" --job-name=ridesweep-merge \
        --time=01:00:00 --cpus-per-task=4 --output=ridesweep-%j-merge.log \
        "${SBATCH_OPTS[@]}" \
        --wrap="$RIDESWEEP merge $OUT/shards/* --out $OUT")
    echo "submitted shards $TASKS of $N as job $jid and their merge into $OUT as job ${mid%%;*}"
    exit 0
fi

# Inside the array (--array=1-N): this task is shard K of N.
K=$SLURM_ARRAY_TASK_ID
"$RIDESWEEP" sweep "$SWEEP" \
    --shard "$K/$N" \
    --out "$OUT/shards/$K" \
    --backend "$BACKEND" --precision "$PRECISION" \
    "${CHUNK[@]}" --resume
