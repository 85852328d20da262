#!/usr/bin/env python3
"""Oracle: gazeline's XDF reader against pyxdf, the reference reader of the format.

For each XDF file given, `gazeline inspect --json FILE` must agree with
`pyxdf.load_xdf(FILE, dejitter_timestamps=False)` (clock offsets fitted and clock resets
handled, pyxdf's defaults; no dejittering, which gazeline does not do) on every stream: its
name, type, channel count and format, the number of samples, the first and last time stamp on
the recorder's clock, and the clock segments (sample ranges, and each segment's first and last
time). Times to 1 microsecond.

Usage: check_xdf.py GAZELINE FILE.xdf [FILE.xdf ...]
"""
import json
import subprocess
import sys

import pyxdf

TOL_S = 1e-6


def main():
    gazeline, files = sys.argv[1], sys.argv[2:]
    failures = 0
    for path in files:
        ours = json.loads(
            subprocess.run(
                [gazeline, "inspect", "--json", path], check=True, capture_output=True, text=True
            ).stdout
        )
        assert ours["kind"] == "xdf", f"{path}: gazeline did not read it as XDF: {ours['kind']}"
        theirs, _ = pyxdf.load_xdf(path, dejitter_timestamps=False)
        by_id = {s["id"]: s for s in ours["streams"]}
        problems = []
        if len(by_id) != len(theirs):
            problems.append(f"{len(by_id)} streams, pyxdf {len(theirs)}")
        for t in theirs:
            info = t["info"]
            sid = int(info["stream_id"])
            o = by_id.get(sid)
            if o is None:
                problems.append(f"stream {sid} missing")
                continue
            stamps = t["time_stamps"]
            expect = {
                "name": info["name"][0],
                "type": info["type"][0],
                "channel_count": int(info["channel_count"][0]),
                "channel_format": info["channel_format"][0],
                "samples": len(stamps),
            }
            for k, v in expect.items():
                if o[k] != v:
                    problems.append(f"stream {sid} {k}: {o[k]!r}, pyxdf {v!r}")
            if len(stamps):
                for key, v in (("first_time_s", stamps[0]), ("last_time_s", stamps[-1])):
                    if abs(o[key] - v) > TOL_S:
                        problems.append(f"stream {sid} {key}: {o[key]!r}, pyxdf {v!r}")
                segs = [tuple(s["samples"]) for s in o["clock_segments"]]
                theirs_segs = [tuple(s) for s in info["clock_segments"]]
                if info["clock_segments"] and segs != theirs_segs:
                    problems.append(f"stream {sid} clock segments {segs}, pyxdf {theirs_segs}")
                for s in o["clock_segments"]:
                    a, b = s["samples"]
                    for key, i in (("first_time_s", a), ("last_time_s", b)):
                        if abs(s[key] - stamps[i]) > TOL_S:
                            problems.append(
                                f"stream {sid} segment {a}..{b} {key}: {s[key]!r}, pyxdf {stamps[i]!r}"
                            )
        if problems:
            failures += 1
            print(f"FAIL {path}:")
            for p in problems:
                print(f"  {p}")
        else:
            print(f"ok   {path}: {len(theirs)} streams agree with pyxdf {pyxdf.__version__}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
