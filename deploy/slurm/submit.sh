#!/bin/bash
# Submit the whole chain: ingest (array) -> merge -> export (array) -> merge of the exports, each
# step starting only when the one before succeeded (--dependency=afterok). Prints the job ids.
#
#   SESSIONS=/data/sessions WORK=/scratch/gz SHARDS=64 GAZELINE=/opt/gazeline/bin/gazeline \
#       FORMAT=lerobot-v3 deploy/slurm/submit.sh
#
# Extra sbatch options for every job (partition, account): SBATCH_OPTS="-p cpu -A mylab".
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
: "${SESSIONS:?}" "${WORK:?}" "${SHARDS:=4}" "${GAZELINE:=gazeline}" "${FORMAT:=lerobot-v3}"
mkdir -p "$WORK/logs"
vars="ALL,GAZELINE=$GAZELINE,SESSIONS=$SESSIONS,WORK=$WORK,FORMAT=$FORMAT,GAZELINE_SHARD_COUNT=$SHARDS"
sub() { sbatch --parsable --chdir="$WORK/logs" --export="$vars" ${SBATCH_OPTS:-} "$@"; }
ingest=$(sub --array="0-$((SHARDS - 1))" "$here/ingest.sbatch")
merge=$(sub --dependency="afterok:$ingest" "$here/merge.sbatch")
export_=$(sub --dependency="afterok:$merge" --array="0-$((SHARDS - 1))" "$here/export.sbatch")
final=$(sub --dependency="afterok:$export_" "$here/export-merge.sbatch")
echo "ingest=$ingest merge=$merge export=$export_ export_merge=$final"
