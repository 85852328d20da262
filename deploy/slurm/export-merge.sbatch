#!/bin/bash
# After every export task: the shard exports into one export, $WORK/export.
#SBATCH --job-name=gazeline-export-merge
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=04:00:00
#SBATCH --output=gazeline-export-merge-%j.out
set -euo pipefail
: "${GAZELINE:=gazeline}" "${WORK:?set WORK}" "${GAZELINE_SHARD_COUNT:?}"
shards=()
for ((i = 0; i < GAZELINE_SHARD_COUNT; i++)); do shards+=("$WORK/shards/export/$i"); done
"$GAZELINE" -q merge "$WORK/export" "${shards[@]}"
