#!/bin/bash
# A navfuse study as a Slurm job array: each array task runs one shard (navfuse reads
# SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT), a dependent job merges the
# shards into one report. Submit from the repository root on a cluster with navfuse on the PATH:
#
#   STUDY=config/studies/seed-grid.toml OUT=$PWD/out/seed-grid sbatch --array=0-15 docker/slurm-study.sh
#   sbatch --dependency=afterok:<array job id> --wrap "navfuse report $PWD/out/seed-grid/shard-*"
#
# A shard that was cut off (time limit, pre-emption) is resumed by resubmitting the same array task:
# --resume keeps every run already written.
#SBATCH --job-name=navfuse-study
#SBATCH --cpus-per-task=4
#SBATCH --mem=2G
#SBATCH --time=00:30:00
#SBATCH --output=navfuse-study-%A_%a.log
set -euo pipefail
: "${STUDY:?set STUDY to the study file}"
: "${OUT:?set OUT to the output root}"
exec navfuse study --config "$STUDY" \
  --out "$OUT/shard-${SLURM_ARRAY_TASK_ID}" \
  --jobs "${SLURM_CPUS_PER_TASK:-1}" --resume
