#!/bin/bash
#SBATCH --job-name=softtrack-merge --time=00:30:00
# After every task of the array, whatever its end (submit with --dependency=afterany:<id>
# and --export=ALL,RUN_ID=<id>): merge refuses a shard that did not finish and says how to
# finish it, where an afterok dependency would leave this job pending forever.
name="${NAME:-sweep-gains}"   # the experiment's name, its folder under results/
shards="${SHARDS:-16}"
results="${SCRATCH:-$SLURM_SUBMIT_DIR/results}"
exec softtrack merge --out "$results/$name/$RUN_ID-merged" "$results/$name/$RUN_ID"-shard-*-of-"$shards"
