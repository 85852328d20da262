#!/usr/bin/env bash
# The real-library oracles (tests/oracles/README.md): ingest with the gazeline binary that
# `cargo test` built, then check every MCAP with the Python mcap / mcap-ros2-support reader,
# the XDF reader against pyxdf, and the Neon recording reader (gaze and scene camera) against
# pl-neon-recording.
# Usage: tests/oracles/run.sh [path/to/gazeline]   (default target/debug/gazeline)
set -euo pipefail
cd "$(dirname "$0")/../.."
GAZELINE=${1:-target/debug/gazeline}
PYTHON=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
failed=0
# The shipped sample sessions (image folder + Tobii G3 + RTDE record.py).
"$GAZELINE" ingest sample_logs --out "$tmp/sample_ds" -q
"$PYTHON" tests/oracles/check_mcap.py "$tmp/sample_ds" --sessions sample_logs || failed=1
# A ROS 2 bag written by the rosbags package, not by gazeline, read as a session.
"$GAZELINE" ingest tests/fixtures/ros2_bag_rosbags_writer --out "$tmp/bag_ds" -q
"$PYTHON" tests/oracles/check_mcap.py "$tmp/bag_ds" --sessions tests/fixtures || failed=1
# XDF: the format's public example files and a session recorded through LSL by `synth --lsl`
# (its streams against pyxdf, then the episode it ingests into against the mcap reader).
"$GAZELINE" synth --out "$tmp/lsl" --sessions 1 --seed 3 --lsl -q >/dev/null
"$PYTHON" tests/oracles/check_xdf.py "$GAZELINE" tests/fixtures/xdf/*.xdf \
    "$tmp"/lsl/*/lsl/recording.xdf || failed=1
"$GAZELINE" ingest "$tmp/lsl" --out "$tmp/lsl_ds" -q
"$PYTHON" tests/oracles/check_mcap.py "$tmp/lsl_ds" --sessions "$tmp/lsl" || failed=1
# Neon's native recording folder against pl-neon-recording, Pupil Labs' reader.
"$PYTHON" tests/oracles/check_neon.py "$GAZELINE" tests/fixtures/neon/recording || failed=1
# The same recording's scene camera as a session's camera, frame by frame against it, and the
# episode it ingests into against the mcap reader.
"$PYTHON" tests/oracles/check_scene_camera.py "$GAZELINE" tests/fixtures/neon/session \
    --neon tests/fixtures/neon/recording || failed=1
"$GAZELINE" ingest tests/fixtures/neon/session --out "$tmp/neon_ds" -q
"$PYTHON" tests/oracles/check_mcap.py "$tmp/neon_ds" --sessions tests/fixtures/neon || failed=1
# A Pupil Core recording's world camera against numpy (its .npy) and PyAV (its video).
core=tests/fixtures/pupil_core_recording
"$PYTHON" tests/oracles/check_scene_camera.py "$GAZELINE" "$core/session" \
    --pupil-core "$core/world_timestamps.npy" "$core/world.mp4" || failed=1
"$GAZELINE" ingest "$core/session" --out "$tmp/core_ds" -q
"$PYTHON" tests/oracles/check_mcap.py "$tmp/core_ds" --sessions "$core" || failed=1
exit $failed
