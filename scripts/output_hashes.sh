#!/usr/bin/env bash
# Runs every command that writes files on the shipped sample_logs/ and on a 40-session synth,
# then prints one sha256 per output file, and of every command's stdout and stderr. Run it with
# two builds and `diff` the two listings to show that a change kept the outputs byte for byte
# (used for the workspace restructures).
#
#   scripts/output_hashes.sh target/release/gazeline /tmp/outputs > /tmp/a.sha256
#
# Use the same output folder for both runs: report.json names its absolute paths. What each
# command printed is kept in $out/stdout/ (stdout and stderr apart), so a difference in the
# listing can be read there. VIDEO=0 leaves out the `export --video` runs (they need ffmpeg).
set -euo pipefail
bin=$(realpath "$1")
out=$2
repo=${REPO:-$(cd "$(dirname "$0")/.." && pwd)}
rm -rf "$out"
mkdir -p "$out/stdout"
cd "$out"
# Each run's stdout and stderr go to stdout/<name>.out and .err; the exit code to .rc.
n=0
run() {
    n=$((n + 1))
    local name
    name=$(printf '%03d' "$n")
    set +e
    "$bin" -q "$@" >"stdout/$name.out" 2>"stdout/$name.err"
    echo $? >"stdout/$name.rc"
    set -e
}
# The models by a relative path: reports name the model folders they ran.
cp -r "$repo/sample_logs/models" models

# The demo: ingest, split, segment, export, analyze, sim on sample_logs/.
(cd "$repo" && "$bin" -q demo --out "$out/demo" >"$out/stdout/demo.out" 2>"$out/stdout/demo.err")

# A larger synthetic batch through every command that writes.
run synth --out synth --sessions 40 --seed 1
run synth --out synth-ttl --sessions 1 --seed 5 --sync-ttl
run synth --out synth-lsl --sessions 1 --seed 6 --lsl
run ingest synth --out ds --jobs 2
run split ds --val 0.1 --seed 0 --stratify green_plate
run segment ds
for f in shards lerobot-v3 lerobot-v2.1; do run export ds --format "$f" --out "export-$f"; done
if [ "${VIDEO:-1}" = 1 ]; then
    run export ds --format lerobot-v3 --video --out export-v3-video
    run export ds --format lerobot-v2.1 --video --video-codec h264 --out export-v21-video
fi
# Sharded ingest and export, merged.
for k in 1 2; do run ingest synth --out "ds-shard$k" --shard "$k/2" --jobs 2; done
run merge ds-merged ds-shard1 ds-shard2
for k in 1 2; do run export ds --format lerobot-v3 --out "export-shard$k" --shard "$k/2"; done
run merge export-merged export-shard1 export-shard2
run ingest synth-ttl synth-lsl --out ds-sync
for s in synth-ttl/*/; do run clocks "$s"; done
cp -r synth-ttl synth-ttl-written
for s in synth-ttl-written/*/; do run clocks "$s" --write; done
run clocks "$(ls -d synth/*/ | head -n 1)" --hand
run analyze ds --model "models/gaze_transformer" --baseline "models/gaze_lstm" \
    --baseline "models/gaze_nonseq" --rrd analysis.rrd --figures figures --report report.json
run evaluate ds --model "models/gaze_transformer" --model "models/gaze_lstm"
run sim --model models/gaze_transformer --policy models/policy_transformer --trials 3 --seed 11 \
    --out sim
for d in ds ds-merged export-shards export-lerobot-v3 export-lerobot-v2.1 export-merged demo/dataset; do
    run verify "$d" --json
done
# inspect on every output kind, and on every fixture of the repository (text and JSON; the
# fixtures by their path relative to the repository, so the two runs print the same).
for p in ds ds/episodes/*.mcap export-shards export-lerobot-v3 export-lerobot-v2.1 models/* \
    synth-lsl/*/lsl/*.xdf synth/*/; do
    run inspect "$p" --json
done
(
    cd "$repo"
    find tests/fixtures sample_logs -mindepth 1 ! -path '*/models/*' -print | sort | while read -r p; do
        for flag in "" --json; do
            n=$((n + 1))
            name=$(printf 'fixture-%04d' "$n")
            set +e
            # shellcheck disable=SC2086
            "$bin" -q inspect "$p" $flag >"$out/stdout/$name.out" 2>"$out/stdout/$name.err"
            echo "$p $flag $?" >"$out/stdout/$name.rc"
            set -e
        done
    done
)
find . -type f ! -name '.gazeline.lock' ! -name '*.rrd' -print0 | sort -z | xargs -0 sha256sum
# A Rerun recording carries fresh store ids and write times on every run, so an .rrd is compared
# by its content as `inspect` reads it (entities, counts, blueprint), not by its bytes.
for r in analysis.rrd demo/analysis.rrd sim/*/*.rrd sim/*/*/*.rrd; do
    [ -f "$r" ] || continue
    echo "$("$bin" -q inspect "$r" --json | grep -v '"bytes"' | sha256sum | cut -d' ' -f1)  ./$r (inspect)"
done
