#!/usr/bin/env python3
"""Oracle: gazeline's Neon native recording reader against pl-neon-recording, Pupil Labs' own
reader of the folders the Neon Companion app writes.

For each recording folder given, `gazeline inspect --json FOLDER` must agree with
`NeonRecording(FOLDER).gaze` and `.worn` on the number of gaze samples (both cut data and time
to the shorter; gazeline counts the cut records as truncated, and its records are the kept
samples plus those), the first and last time stamp (to 1 microsecond), and the lost samples
(not worn, or a non-finite point).

Usage: check_neon.py GAZELINE FOLDER [FOLDER ...]
"""
import json
import subprocess
import sys

import numpy as np
from pupil_labs.neon_recording import NeonRecording

TOL_S = 1e-6


def main():
    gazeline, folders = sys.argv[1], sys.argv[2:]
    failures = 0
    for path in folders:
        ours = json.loads(
            subprocess.run(
                [gazeline, "inspect", "--json", path], check=True, capture_output=True, text=True
            ).stdout
        )
        rec = NeonRecording(path)
        gaze, worn = rec.gaze, rec.worn
        t = np.asarray(gaze.time, dtype=np.int64)
        point = np.asarray(gaze.point, dtype=np.float64)
        worn_v = np.asarray(worn.worn)[: len(t)]
        lost = int(np.sum((worn_v == 0) | ~np.isfinite(point).all(axis=1)))
        problems = []
        if ours["format"]["format"] != "neon_recording":
            problems.append(f"read as {ours['format']}")
        if ours["samples"] != len(t):
            problems.append(f"{ours['samples']} samples, pl-neon-recording {len(t)}")
        dropped = sum(ours["dropped"].values())
        if ours["records"] - dropped != ours["samples"]:
            problems.append(f"records {ours['records']} - dropped {dropped} != samples")
        span = ours["span_device_s"]
        for name, got, want in [("first", span["start_s"], t[0]), ("last", span["end_s"], t[-1])]:
            want_s = want // 1_000_000_000 + (want % 1_000_000_000) * 1e-9
            if abs(got - want_s) > TOL_S:
                problems.append(f"{name} time {got} vs {want_s}")
        if ours["gaze"]["lost_samples"] != lost:
            problems.append(f"{ours['gaze']['lost_samples']} lost samples, pl-neon-recording {lost}")
        if problems:
            failures += 1
            print(f"FAIL {path}: " + "; ".join(problems))
        else:
            print(f"ok   {path}: {len(t)} samples, {lost} lost, {dropped} records cut")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
