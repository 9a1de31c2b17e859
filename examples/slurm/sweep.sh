#!/bin/bash
#SBATCH --job-name=softtrack-sweep --array=1-16 --cpus-per-task=8 --time=02:00:00 --requeue
# One shard of a sweep per array task. A task that Slurm requeues (preempted, or its node
# failed) runs this again with the same ids and goes on with its own run folder. To resubmit
# failed tasks into the same run:  RUN_ID=<array job id> sbatch --array=<K,...> sweep.sh
# EXPERIMENT and SHARDS (the array's size) may be set with --export.
experiment="${EXPERIMENT:-experiments/sweep-gains.toml}"
shards="${SHARDS:-16}"
results="${SCRATCH:-$SLURM_SUBMIT_DIR/results}"
exec softtrack run "$experiment" --quiet --jobs "$SLURM_CPUS_PER_TASK" \
    --shard "$SLURM_ARRAY_TASK_ID/$shards" --run-id "${RUN_ID:-$SLURM_ARRAY_JOB_ID}" --results "$results"
