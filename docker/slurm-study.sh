#!/bin/bash
# A navfuse study as a Slurm job array: each array task runs one shard (navfuse reads
# SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT), a dependent job merges the
# shards into one report. Submit from the repository root on a cluster with navfuse on the PATH:
#
#   STUDY=config/studies/seed-grid.toml OUT=$PWD/out/seed-grid SHARDS=16 sbatch --array=0-15 docker/slurm-study.sh
#   sbatch --dependency=afterok:<array job id> --wrap "navfuse report $PWD/out/seed-grid/shard-*"
#
# A shard that was cut off (time limit, pre-emption) is resumed by resubmitting the same array task
# (`sbatch --array=5 …` with the same SHARDS): the shard is passed explicitly as TASK_ID/SHARDS, never
# derived from the array's size (a one-task array would make it shard 0 of 1 and run everything), and
# --resume keeps every run already written (and refuses results of another build).
#SBATCH --job-name=navfuse-study
#SBATCH --cpus-per-task=4
#SBATCH --mem=2G
#SBATCH --time=00:30:00
#SBATCH --output=navfuse-study-%A_%a.log
set -euo pipefail
: "${STUDY:?set STUDY to the study file}"
: "${OUT:?set OUT to the output root}"
: "${SHARDS:?set SHARDS to the number of shards (the array indices are 0 … SHARDS-1)}"
: "${SLURM_ARRAY_TASK_ID:?run as a Slurm array task}"
if [ "$SLURM_ARRAY_TASK_ID" -ge "$SHARDS" ]; then
  echo "array task $SLURM_ARRAY_TASK_ID is outside 0 … $((SHARDS - 1))" >&2
  exit 2
fi
exec navfuse study --config "$STUDY" --shard "${SLURM_ARRAY_TASK_ID}/${SHARDS}" \
  --out "$OUT/shard-${SLURM_ARRAY_TASK_ID}" \
  --jobs "${SLURM_CPUS_PER_TASK:-1}" --resume
