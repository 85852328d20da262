#!/bin/bash
# One array task of a sharded ingest: shard K = SLURM_ARRAY_TASK_ID + 1 of GAZELINE_SHARD_COUNT,
# written to $WORK/shards/ingest/<task id>. Submitted by submit.sh; re-run one failed index alone
# with `sbatch --array=<index> --export=ALL,... deploy/slurm/ingest.sbatch` (docs/scale.md).
#SBATCH --job-name=gazeline-ingest
#SBATCH --cpus-per-task=1
#SBATCH --mem=2G
#SBATCH --time=04:00:00
#SBATCH --output=gazeline-ingest-%A_%a.out
set -euo pipefail
: "${GAZELINE:=gazeline}" "${SESSIONS:?set SESSIONS to the folder of sessions}" "${WORK:?set WORK}"
: "${GAZELINE_SHARD_COUNT:?set GAZELINE_SHARD_COUNT to the number of array tasks}"
export GAZELINE_SHARD_COUNT
"$GAZELINE" -q ingest "$SESSIONS" --out "$WORK/shards/ingest/$SLURM_ARRAY_TASK_ID" \
    --shard auto --jobs "${SLURM_CPUS_PER_TASK:-1}" ${INGEST_ARGS:-}
