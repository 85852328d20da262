#!/bin/bash
# The sharded pipeline on a real Slurm, on this one machine, compared with a single process.
#
#   sudo bash scripts/slurm_local_test.sh            # as root: installs and starts Slurm
#
# 1. installs Debian's slurm-wlm and munge when missing (apt-get);
# 2. starts a one-node cluster on localhost: munged, slurmctld, slurmd, with a minimal
#    slurm.conf of its own (under $WORK/slurm, through SLURM_CONF; /etc/slurm is not touched);
# 3. builds gazeline (or takes $GAZELINE), writes $SESSIONS_N synthetic sessions (`synth`);
# 4. submits deploy/slurm/submit.sh with SHARDS=4 array tasks: ingest -> merge -> export ->
#    merge of the exports (afterok dependencies), and waits for it;
# 5. runs the same sessions in one process (ingest --jobs, export) and compares: every episode
#    file and report byte-identical, dataset.json byte-identical (the shard history is in
#    merge.json beside it), the export byte-identical (statistics included);
# 6. stops the daemons it started (KEEP=1 leaves them running) and prints the timings.
#
# Settings (environment): WORK (default /tmp/gazeline-slurm), SESSIONS_N (8), SEED (19),
# SHARDS (4), FORMAT (lerobot-v3), GAZELINE (a built binary; default: cargo build), CARGO_TARGET_DIR.
# Exit code 0 only when every comparison holds.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
WORK="${WORK:-/tmp/gazeline-slurm}"
SESSIONS_N="${SESSIONS_N:-8}"
SEED="${SEED:-19}"
SHARDS="${SHARDS:-4}"
FORMAT="${FORMAT:-lerobot-v3}"
t0=$(date +%s)
stamp() { echo "[$(($(date +%s) - t0)) s] $*"; }

if [ "$(id -u)" != 0 ]; then
    echo "run as root: it installs packages and starts munged, slurmctld and slurmd" >&2
    exit 1
fi

# 1. Packages.
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    stamp "installing slurm-wlm and munge"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi
stamp "$(slurmctld -V)"

# 3a. gazeline.
if [ -z "${GAZELINE:-}" ]; then
    stamp "building gazeline"
    (cd "$repo" && cargo build --locked --bin gazeline)
    GAZELINE="${CARGO_TARGET_DIR:-$repo/target}/debug/gazeline"
fi
GAZELINE="$(readlink -f "$GAZELINE")"

rm -rf "$WORK"
mkdir -p "$WORK/slurm/state" "$WORK/slurm/spool" "$WORK/logs"

# 2. The cluster.
host="$(hostname -s)"
cpus="$(nproc)"
mem_mb=$(($(awk '/MemTotal/{print $2}' /proc/meminfo) / 1024 - 512))
export SLURM_CONF="$WORK/slurm/slurm.conf"
cat >"$SLURM_CONF" <<CONF
ClusterName=gazeline-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$WORK/slurm/state
SlurmdSpoolDir=$WORK/slurm/spool
SlurmctldPidFile=$WORK/slurm/slurmctld.pid
SlurmdPidFile=$WORK/slurm/slurmd.pid
SlurmctldLogFile=$WORK/slurm/slurmctld.log
SlurmdLogFile=$WORK/slurm/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
ReturnToService=2
MpiDefault=none
MinJobAge=3600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF

started=()
cleanup() {
    if [ "${KEEP:-0}" = 1 ]; then
        echo "daemons left running (SLURM_CONF=$SLURM_CONF): ${started[*]:-}"
        return
    fi
    for pidfile in "$WORK/slurm/slurmd.pid" "$WORK/slurm/slurmctld.pid"; do
        [ -f "$pidfile" ] && kill "$(cat "$pidfile")" 2>/dev/null || true
    done
    if [ -n "${munged_started:-}" ] && [ -f /run/munge/munged.pid ]; then
        kill "$(cat /run/munge/munged.pid)" 2>/dev/null || true
    fi
}
trap cleanup EXIT

if ! pgrep -x munged >/dev/null; then
    [ -s /etc/munge/munge.key ] || { mungekey --create --force >/dev/null 2>&1 ||
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 2>/dev/null; }
    chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge
    runuser -u munge -- /usr/sbin/munged
    munged_started=1
    started+=(munged)
fi
munge -n | unmunge >/dev/null
slurmctld -c -f "$SLURM_CONF"
started+=(slurmctld)
slurmd -f "$SLURM_CONF"
started+=(slurmd)
for _ in $(seq 60); do
    state=$(sinfo -h -N -o '%t' 2>/dev/null | head -1 || true)
    [ "$state" = idle ] && break
    sleep 1
done
stamp "cluster up: node $host, $cpus CPUs, state ${state:-unknown}"
[ "$state" = idle ] || { sinfo -N -l; tail -20 "$WORK/slurm/slurmd.log"; exit 1; }

# 3b. Sessions.
stamp "synth $SESSIONS_N sessions (seed $SEED)"
"$GAZELINE" -q synth --out "$WORK/sessions" --sessions "$SESSIONS_N" --seed "$SEED" >/dev/null
stamp "sessions written"

# 4. The array chain.
t_chain=$(date +%s)
ids=$(SESSIONS="$WORK/sessions" WORK="$WORK" SHARDS="$SHARDS" GAZELINE="$GAZELINE" FORMAT="$FORMAT" \
    bash "$repo/deploy/slurm/submit.sh")
stamp "submitted: $ids"
eval "$ids"
while squeue -h -o '%i' | grep -q .; do
    sleep 2
done
t_chain=$(($(date +%s) - t_chain))
stamp "queue empty after $t_chain s"
failed=0
for job in "$ingest" "$merge" "$export" "$export_merge"; do
    scontrol -o show job "$job" | while read -r line; do
        id=$(grep -o 'JobId=[0-9]*' <<<"$line" | head -1)
        task=$(grep -o 'ArrayTaskId=[0-9]*' <<<"$line" || true)
        st=$(grep -o 'JobState=[A-Z_]*' <<<"$line")
        start=$(grep -o 'StartTime=[^ ]*' <<<"$line" | cut -d= -f2)
        end=$(grep -o 'EndTime=[^ ]*' <<<"$line" | cut -d= -f2)
        secs=$(($(date -d "$end" +%s) - $(date -d "$start" +%s)))
        echo "  $(grep -o 'JobName=[^ ]*' <<<"$line") $id ${task:-} $st ${secs} s"
    done
    if scontrol -o show job "$job" | grep -v -q 'JobState=COMPLETED'; then failed=1; fi
done
if [ "$failed" = 1 ]; then
    echo "FAIL: a job did not complete; logs in $WORK/logs" >&2
    tail -n 20 "$WORK"/logs/*.out >&2 || true
    exit 1
fi

# 5. One process, the same sessions.
stamp "single process: ingest --jobs $cpus"
t_single=$(date +%s)
"$GAZELINE" -q ingest "$WORK/sessions" --out "$WORK/single" --jobs "$cpus" >/dev/null
t_single_ingest=$(($(date +%s) - t_single))
"$GAZELINE" -q export "$WORK/single" --format "$FORMAT" --out "$WORK/single_export" >/dev/null
t_single=$(($(date +%s) - t_single))
stamp "single process done in $t_single s (ingest $t_single_ingest s)"

status=0
compare() { # what, single, merged, excluded names
    local what="$1" a="$2" b="$3"
    shift 3
    local ex=()
    for e in "$@"; do ex+=(-x "$e"); done
    if diff -r -q "${ex[@]}" "$a" "$b" >"$WORK/diff-$what.txt"; then
        echo "  $what: identical ($(find "$a" -type f | wc -l) files)"
    else
        echo "  $what: DIFFERENT:"
        head -20 "$WORK/diff-$what.txt"
        status=1
    fi
}
stamp "comparing"
compare episodes "$WORK/single/episodes" "$WORK/dataset/episodes"
compare reports "$WORK/single/reports" "$WORK/dataset/reports"
if cmp -s "$WORK/single/dataset.json" "$WORK/dataset/dataset.json"; then
    echo "  dataset.json: identical (shard history in merge.json: $(grep -c '"dir"' "$WORK/dataset/merge.json") shards)"
else
    echo "  dataset.json: DIFFERENT"
    status=1
fi
compare export "$WORK/single_export" "$WORK/export"
stats=meta/stats.json
[ "$FORMAT" = shards ] && stats=stats.json
if cmp -s "$WORK/single_export/$stats" "$WORK/export/$stats"; then
    echo "  statistics ($stats): identical, quantiles included"
else
    echo "  statistics: DIFFERENT"
    status=1
fi
"$GAZELINE" -q verify "$WORK/dataset" >/dev/null && echo "  gazeline verify (merged dataset): OK" || status=1
"$GAZELINE" -q verify "$WORK/export" >/dev/null && echo "  gazeline verify (merged export): OK" || status=1

episodes=$(ls "$WORK/dataset/episodes" | grep -c '\.mcap$')
stamp "done: $episodes episodes, $SHARDS array tasks; chain $t_chain s, single process $t_single s"
if [ "$status" = 0 ]; then echo "PASS"; else echo "FAIL"; fi
exit "$status"
