#!/usr/bin/env python3
"""Load a gazeline LeRobot export with the real lerobot (offline) and compare frames with the
gazeline source Parquet.

    HF_HUB_OFFLINE=1 python scripts/check_lerobot_export.py --export DIR --dataset DATASET

lerobot 0.4.x reads v3.0 exports, lerobot 0.3.3 reads v2.1 exports (the script works with both).
For the first and last frame of the first and last episode it compares observation.state,
action, gaze.left_px / gaze.valid and both cameras' pixels (lerobot's float CHW in [0, 1] times
255 against the source JPEG/PNG decoded by PIL) with `DATASET/episodes/<id>.parquet`. Exits 1
on any mismatch.
"""
import argparse
import io
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pyarrow.parquet as pq
from PIL import Image


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--export", required=True, type=Path)
    ap.add_argument("--dataset", required=True, type=Path)
    args = ap.parse_args()

    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = json.loads((args.export / "meta/info.json").read_text())
    splits = json.loads((args.export / "meta/splits.json").read_text())
    ds = LeRobotDataset("gazeline/check", root=args.export)
    version = getattr(lerobot, "__version__", "?")
    print(f"lerobot {version}: codebase_version {info['codebase_version']}, "
          f"{ds.num_episodes} episodes, {ds.num_frames} frames, fps {ds.fps}, "
          f"splits {info['splits']}")
    print(f"  tasks: {ds.meta.tasks if hasattr(ds.meta, 'tasks') else '?'}".replace("\n", " | "))
    stats = ds.meta.stats
    print(f"  stats keys: {sorted(stats)[:6]}... ({len(stats)})")
    print(f"  stats observation.state mean[0:3] {np.asarray(stats['observation.state']['mean'])[:3]}, "
          f"image left mean {np.asarray(stats['observation.images.left']['mean']).ravel()}")

    def bounds(ep):
        if hasattr(ds, "episode_data_index"):  # 0.3.x
            return int(ds.episode_data_index["from"][ep]), int(ds.episode_data_index["to"][ep])
        e = ds.meta.episodes[ep]  # 0.4.x
        return int(e["dataset_from_index"]), int(e["dataset_to_index"])

    failures = 0
    n = ds.num_episodes
    for ep in sorted({0, n - 1}):
        ep_id = splits["episodes"][ep]["episode_id"]
        source = pq.read_table(args.dataset / "episodes" / f"{ep_id}.parquet").to_pylist()
        lo, hi = bounds(ep)
        for idx in (lo, hi - 1):
            item = ds[idx]
            fi = int(item["frame_index"])
            src = source[fi]
            checks = []
            def cmp(name, got, want, atol=0.0):
                got = np.asarray(got, dtype=np.float64).ravel()
                want = np.asarray(want, dtype=np.float64).ravel()
                ok = got.shape == want.shape and np.allclose(got, want, atol=atol, rtol=0)
                checks.append((name, ok, float(np.max(np.abs(got - want))) if got.shape == want.shape else None))
                return ok
            cmp("state", item["observation.state"].numpy(), src["state"])
            cmp("action", item["action"].numpy(), src["action"])
            valid = src["gaze_left_px"] is not None
            cmp("gaze.valid", [bool(item["gaze.valid"])], [valid])
            if valid:
                cmp("gaze.left_px", item["gaze.left_px"].numpy(), src["gaze_left_px"])
            cmp("timestamp", [float(item["timestamp"])], [src["timestamp"]], atol=1e-6)
            for cam, col in (("left", "image_left"), ("right", "image_right")):
                got = np.round(item[f"observation.images.{cam}"].numpy() * 255.0)  # CHW
                want = np.asarray(Image.open(io.BytesIO(src[col])).convert("RGB")).transpose(2, 0, 1)
                cmp(f"image.{cam}", got, want)
            task = item.get("task")
            want_task = src["subtask"] if src["subtask"] is not None else info and None
            bad = [c for c in checks if not c[1]]
            failures += len(bad)
            print(f"  episode {ep} ({ep_id}, {splits['episodes'][ep]['split']}) index {idx} frame {fi}: "
                  f"task {task!r} (source subtask {src['subtask']!r}); "
                  + ", ".join(f"{name} {'ok' if ok else 'MISMATCH'} (max |d| {d:.3g})" for name, ok, d in checks))
            print(f"    state[0:3] lerobot {item['observation.state'].numpy()[:3]} source {np.asarray(src['state'][:3])}; "
                  f"gaze lerobot {item['gaze.left_px'].numpy()} source {src['gaze_left_px']}; "
                  f"pixel[0,0,0] left lerobot {float(item['observation.images.left'][0,0,0])*255:.0f}")
    print("OK: all compared values match" if failures == 0 else f"FAILED: {failures} mismatches")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
