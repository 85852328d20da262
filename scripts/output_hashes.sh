#!/usr/bin/env bash
# Runs every command that writes files on the shipped sample_logs/ and on a 40-session synth,
# then prints one sha256 per output file. Run it with two builds and `diff` the two listings to
# show that a change kept the outputs byte for byte (used for the workspace restructure).
#
#   scripts/output_hashes.sh target/release/gazeline /tmp/outputs > /tmp/a.sha256
#
# Use the same output folder for both runs: report.json names its absolute paths.
set -euo pipefail
bin=$(realpath "$1")
out=$2
repo=${REPO:-$(cd "$(dirname "$0")/.." && pwd)}
rm -rf "$out"
mkdir -p "$out"
cd "$out"
run() { "$bin" -q "$@"; }
# The models by a relative path: reports name the model folders they ran.
cp -r "$repo/sample_logs/models" models

# The demo: ingest, split, segment, export, analyze on sample_logs/.
(cd "$repo" && "$bin" -q demo --out "$out/demo" >/dev/null)

# A larger synthetic batch through every command that writes.
run synth --out synth --sessions 40 --seed 1 >/dev/null
run ingest synth --out ds --jobs 2
run split ds --val 0.1 --seed 0 --stratify green_plate
run segment ds
for f in shards lerobot-v3 lerobot-v2.1; do run export ds --format "$f" --out "export-$f"; done
run analyze ds --model "models/gaze_transformer" --baseline "models/gaze_lstm" \
    --baseline "models/gaze_nonseq" --rrd analysis.rrd --figures figures --report report.json
run evaluate ds --model "models/gaze_transformer" --model "models/gaze_lstm" > evaluate.txt
for d in ds export-shards export-lerobot-v3 export-lerobot-v2.1 demo/dataset; do
    run verify "$d" --json > "verify-$(echo "$d" | tr / _).json"
done
find . -type f ! -name '.gazeline.lock' ! -name '*.rrd' -print0 | sort -z | xargs -0 sha256sum
# A Rerun recording carries fresh store ids and write times on every run, so an .rrd is compared
# by its content as `inspect` reads it (entities, counts, blueprint), not by its bytes.
for r in analysis.rrd demo/analysis.rrd; do
    echo "$(run inspect "$r" --json | grep -v '"bytes"' | sha256sum | cut -d' ' -f1)  ./$r (inspect)"
done
