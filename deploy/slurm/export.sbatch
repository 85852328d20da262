#!/bin/bash
# One array task of a sharded export of $WORK/dataset: the K-th contiguous share of the episodes,
# to $WORK/shards/export/<task id>.
#SBATCH --job-name=gazeline-export
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --output=gazeline-export-%A_%a.out
set -euo pipefail
: "${GAZELINE:=gazeline}" "${WORK:?set WORK}" "${FORMAT:=lerobot-v3}" "${GAZELINE_SHARD_COUNT:?}"
export GAZELINE_SHARD_COUNT RAYON_NUM_THREADS="${SLURM_CPUS_PER_TASK:-1}"
"$GAZELINE" -q export "$WORK/dataset" --format "$FORMAT" \
    --out "$WORK/shards/export/$SLURM_ARRAY_TASK_ID" --shard auto ${EXPORT_ARGS:-}
