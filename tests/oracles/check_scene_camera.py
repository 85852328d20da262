#!/usr/bin/env python3
"""Oracle: a head-worn tracker's scene camera, as gazeline ingests it, against the device
maker's reader or the libraries the device wrote with:
- `--neon RECORDING`: a Neon native recording, read by pl-neon-recording (Pupil Labs' own
  reader, which decodes the video with PyAV);
- `--pupil-core TIMESTAMPS VIDEO`: a Pupil Core recording, its `world_timestamps.npy` read by
  numpy and its `world.mp4` decoded by PyAV.

gazeline ingests SESSION (a session whose camera is that scene camera), then the episode MCAP
is read with the Python `mcap` reader and `mcap-ros2-support`. Every raw frame on
`/camera/left/image/compressed` must be one of the reference's frames: the same time (the
message's stamp plus the episode's `t_origin_s`, to 1 microsecond) and the same picture (the
JPEG decoded by PyAV against the reference's decoded frame: mean absolute difference under 3
levels, gazeline's JPEG re-encoding by ffmpeg (-q:v 2) included); the right topic carries the
same bytes at the same times (one camera); and there are as many raw frames as the reference
has frames with a time (gazeline counts a time without a frame as dropped, pl-neon-recording
cuts it).

Usage: check_scene_camera.py GAZELINE SESSION (--neon RECORDING | --pupil-core TIMESTAMPS VIDEO)
"""
import json
import pathlib
import subprocess
import sys
import tempfile

import av
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

TOL_S = 1e-6
MAX_MEAN_ABS = 3.0


# libav's note that JPEG's full-range YUV is a "deprecated pixel format" is not a problem here.
av.logging.set_level(av.logging.ERROR)


def decode_jpeg(data):
    codec = av.CodecContext.create("mjpeg", "r")
    frames = codec.decode(av.Packet(bytes(data)))
    return frames[0].to_ndarray(format="rgb24").astype(np.float64)


def reference(args):
    """(name, frame times in s, frame k as an RGB float array)."""
    if args[0] == "--neon":
        from pupil_labs.neon_recording import NeonRecording

        scene = NeonRecording(args[1]).scene
        ns = np.asarray(scene.time, dtype=np.int64)
        times = ns // 1_000_000_000 + (ns % 1_000_000_000) * 1e-9
        return "pl-neon-recording", times, lambda k: scene[k].bgr[:, :, ::-1].astype(np.float64)
    if args[0] == "--pupil-core":
        times = np.load(args[1])
        with av.open(args[2]) as container:
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
        times = times[: len(frames)]
        return "numpy + PyAV", times, lambda k: frames[k].astype(np.float64)
    sys.exit(f"unknown reference {args[0]!r}: --neon RECORDING or --pupil-core TIMESTAMPS VIDEO")


def main():
    gazeline, session = sys.argv[1], sys.argv[2]
    name, want_s, frame = reference(sys.argv[3:])
    # Again: importing pl-neon-recording resets PyAV's log level.
    av.logging.set_level(av.logging.ERROR)
    problems = []
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "ds"
        subprocess.run([gazeline, "ingest", session, "--out", str(out), "-q"], check=True)
        mcaps = sorted((out / "episodes").glob("*.mcap"))
        if len(mcaps) != 1:
            print(f"FAIL {session}: {len(mcaps)} episodes, expected 1")
            sys.exit(1)
        with open(mcaps[0], "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
            t_origin = float(meta["episode"].get("t_origin_s", "0"))
            sides = {"left": [], "right": []}
            for _, channel, message, msg in reader.iter_decoded_messages(
                topics=["/camera/left/image/compressed", "/camera/right/image/compressed"]
            ):
                side = "left" if "/left/" in channel.topic else "right"
                stamp = msg.header.stamp
                sides[side].append((stamp.sec + stamp.nanosec * 1e-9 + t_origin, bytes(msg.data)))
    left, right = sides["left"], sides["right"]
    if len(left) != len(want_s):
        problems.append(f"{len(left)} raw frames, {name} has {len(want_s)} scene frames")
    if [t for t, _ in left] != [t for t, _ in right] or [d for _, d in left] != [d for _, d in right]:
        problems.append("the right image topic is not the left one (one scene camera)")
    worst = 0.0
    for t, data in left:
        k = int(np.argmin(np.abs(want_s - t)))
        if abs(want_s[k] - t) > TOL_S:
            problems.append(f"frame at {t:.9f} s is not a scene frame time (nearest {want_s[k]:.9f})")
            continue
        ours = decode_jpeg(data)
        theirs = frame(k)
        if ours.shape != theirs.shape:
            problems.append(f"frame {k}: {ours.shape} px, {name} {theirs.shape}")
            continue
        diff = float(np.mean(np.abs(ours - theirs)))
        worst = max(worst, diff)
        if diff > MAX_MEAN_ABS:
            problems.append(f"frame {k} at {t:.9f} s: mean abs difference {diff:.2f} levels")
    if problems:
        print(f"FAIL {session}: " + "; ".join(problems[:5]))
        sys.exit(1)
    print(
        f"ok   {session}: {len(left)} scene frames on {name}'s times, "
        f"worst mean abs difference {worst:.2f} levels"
    )


if __name__ == "__main__":
    main()
