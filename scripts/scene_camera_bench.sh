#!/usr/bin/env bash
# Ingest speed of a head-worn tracker's scene camera (docs/PERFORMANCE.md, "Scene camera"):
# a Neon recording folder whose scene video is SECONDS of ffmpeg's testsrc2 at Neon's
# 1600 x 1200 px and 30 Hz (H.264), with the gaze of tests/fixtures/neon/recording, as the
# session tests/fixtures/neon/session describes it; ingested twice (the second run must give
# the same bytes), timed with /usr/bin/time.
# Usage: scripts/scene_camera_bench.sh [path/to/gazeline] [SECONDS]   (needs ffmpeg with libx264)
set -euo pipefail
cd "$(dirname "$0")/.."
GAZELINE=$(realpath "${1:-target/release/gazeline}")
SECONDS_OF_VIDEO=${2:-20}
root=$(pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$tmp/rec" "$tmp/session"
cp tests/fixtures/neon/recording/gaze* tests/fixtures/neon/recording/worn* "$tmp/rec/"
ffmpeg -v error -f lavfi -i "testsrc2=size=1600x1200:rate=30" -t "$SECONDS_OF_VIDEO" \
    -c:v libx264 -pix_fmt yuv420p -preset veryfast "$tmp/rec/Neon Scene Camera v1 ps1.mp4"
python3 - "$tmp/rec/Neon Scene Camera v1 ps1.time" "$SECONDS_OF_VIDEO" <<'PY'
import struct, sys
t0 = 1_700_000_000_010_000_000
n = int(float(sys.argv[2]) * 30)
open(sys.argv[1], "wb").write(b"".join(struct.pack("<q", t0 + k * 33_333_333) for k in range(n)))
PY
sed -e 's|"../recording"|"../rec"|g' -e "s|../../../../sample_logs|$root/sample_logs|" \
    tests/fixtures/neon/session/session.toml > "$tmp/session/session.toml"
for run in 1 2; do
    /usr/bin/time -f "run $run: %e s wall, %U s user, %M KB peak RSS" \
        "$GAZELINE" ingest "$tmp/session" --out "$tmp/ds$run" -q > /dev/null
done
cmp "$tmp/ds1/episodes/neon_scene_0001.mcap" "$tmp/ds2/episodes/neon_scene_0001.mcap"
cmp "$tmp/ds1/episodes/neon_scene_0001.parquet" "$tmp/ds2/episodes/neon_scene_0001.parquet"
echo "same bytes twice; video $(stat -c %s "$tmp/rec/Neon Scene Camera v1 ps1.mp4") B," \
    "MCAP $(stat -c %s "$tmp/ds1/episodes/neon_scene_0001.mcap") B"
