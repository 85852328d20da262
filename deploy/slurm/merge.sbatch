#!/bin/bash
# After every ingest task: the shard folders into one dataset, $WORK/dataset (split over the whole).
#SBATCH --job-name=gazeline-merge
#SBATCH --cpus-per-task=1
#SBATCH --mem=2G
#SBATCH --time=04:00:00
#SBATCH --output=gazeline-merge-%j.out
set -euo pipefail
: "${GAZELINE:=gazeline}" "${WORK:?set WORK}" "${GAZELINE_SHARD_COUNT:?}"
shards=()
for ((i = 0; i < GAZELINE_SHARD_COUNT; i++)); do shards+=("$WORK/shards/ingest/$i"); done
"$GAZELINE" -q merge "$WORK/dataset" "${shards[@]}"
