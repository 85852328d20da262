#!/bin/bash
# Throughput of sharded ingest and export: 1, 2 and 4 shard processes running at once (each
# --jobs 1), then the merge, against one process with --jobs 1 and --jobs $(nproc); per-episode
# CPU costs for the projection in docs/PERFORMANCE.md.
#
#   bash scripts/scale_bench.sh [GAZELINE] [SESSIONS] [SEED]
#
# Prints one line per run: what, wall seconds, CPU seconds (user + sys of all its processes),
# episodes, frames. Uses /usr/bin/time when present (GNU time), else bash's `times`.
set -euo pipefail
GAZELINE="$(readlink -f "${1:-target/release/gazeline}")"
N="${2:-16}"
SEED="${3:-5}"
W="${WORK:-/tmp/gazeline-scale}"
FORMAT="${FORMAT:-lerobot-v3}"
rm -rf "$W" && mkdir -p "$W"
if [ -n "${SESSIONS_DIR:-}" ]; then # reuse sessions already written
    ln -s "$(readlink -f "$SESSIONS_DIR")" "$W/sessions"
    N=$(ls "$W/sessions" | wc -l)
else
    "$GAZELINE" -q synth --out "$W/sessions" --sessions "$N" --seed "$SEED" >/dev/null
fi
echo "machine: $(nproc) cores, $(awk '/MemTotal/{printf "%.0f GB", $2/1e6}' /proc/meminfo); load before: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "binary: $GAZELINE; $N sessions (seed $SEED); format $FORMAT"

# Wall and CPU seconds of a command (children included).
measure() { # label, command...
    local label="$1"
    shift
    local t0 c0 t1 c1
    t0=$(date +%s.%N)
    c0=$(awk '{print $14 + $15 + $16 + $17}' /proc/$$/stat)
    "$@"
    t1=$(date +%s.%N)
    c1=$(awk '{print $14 + $15 + $16 + $17}' /proc/$$/stat)
    local tck
    tck=$(getconf CLK_TCK)
    printf "%-44s wall %7.2f s  cpu %7.2f s\n" "$label" "$(echo "$t1 - $t0" | bc)" \
        "$(echo "($c1 - $c0) / $tck" | bc -l)"
}

shards_at_once() { # kind(ingest|export), n
    local kind="$1" n="$2" pids=()
    for k in $(seq 1 "$n"); do
        if [ "$kind" = ingest ]; then
            "$GAZELINE" -q ingest "$W/sessions" --out "$W/i$n/$k" --shard "$k/$n" --jobs 1 >/dev/null &
        else
            RAYON_NUM_THREADS=1 "$GAZELINE" -q export "$W/single1" --format "$FORMAT" \
                --out "$W/e$n/$k" --shard "$k/$n" >/dev/null &
        fi
        pids+=($!)
    done
    for p in "${pids[@]}"; do wait "$p"; done
}

measure "ingest, 1 process --jobs 1" "$GAZELINE" -q ingest "$W/sessions" --out "$W/single1" --jobs 1
measure "ingest, 1 process --jobs $(nproc)" "$GAZELINE" -q ingest "$W/sessions" --out "$W/singleN" --jobs "$(nproc)"
for n in 1 2 4; do
    measure "ingest, $n shard processes at once (--jobs 1)" shards_at_once ingest "$n"
    measure "  merge of the $n dataset shards" "$GAZELINE" -q merge "$W/m$n" $(for k in $(seq 1 "$n"); do echo "$W/i$n/$k"; done)
done
measure "export, 1 process (RAYON_NUM_THREADS=1)" env RAYON_NUM_THREADS=1 "$GAZELINE" -q export "$W/single1" --format "$FORMAT" --out "$W/x1"
measure "export, 1 process ($(nproc) threads)" "$GAZELINE" -q export "$W/single1" --format "$FORMAT" --out "$W/xN"
for n in 1 2 4; do
    measure "export, $n shard processes at once (1 thread)" shards_at_once export "$n"
    measure "  merge of the $n export shards" "$GAZELINE" -q merge "$W/xm$n" $(for k in $(seq 1 "$n"); do echo "$W/e$n/$k"; done)
done
episodes=$(ls "$W/single1/episodes" | grep -c '\.mcap$')
frames=$(grep -o '"frames": [0-9]*' "$W/single1/dataset.json" | awk '{s += $2} END {print s}')
raw=$(find "$W/sessions" -name '*.jpg' | wc -l)
bytes=$(du -sb "$W/single1" | cut -f1)
echo "episodes $episodes, episode frames $frames, raw camera images $raw, dataset $((bytes / 1000000)) MB"
for n in 2 4; do
    cmp -s "$W/m$n/dataset.json" "$W/single1/dataset.json" && diff -r -q -x merge.json "$W/m$n" "$W/single1" >/dev/null &&
        echo "merged $n dataset shards == single process" || echo "merged $n dataset shards DIFFER"
    diff -r -q "$W/xm$n" "$W/x1" >/dev/null && echo "merged $n export shards == single process" ||
        echo "merged $n export shards DIFFER"
done
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
