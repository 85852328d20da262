#!/usr/bin/env python3
"""Load a gazeline LeRobot export with the real lerobot (offline) and compare it with the
gazeline dataset it came from.

    HF_HUB_OFFLINE=1 python scripts/check_lerobot_export.py --export DIR --dataset DATASET

Works with lerobot 0.3.x (v2.1 exports), 0.4.x and 0.7.x (v3.0 exports), image or video
cameras, gazeline or AV-ALOHA gaze names (read from the export's meta/gazeline.json). Checks:

- the dataset loads with `LeRobotDataset(repo_id, root=DIR)`;
- for the first and last frame of the first and last episode: observation.state, action and
  the gaze (pixels, or AV-ALOHA's normalized eyes) equal the source Parquet; the timestamp is
  frame_index / fps; both cameras equal the stored JPEG/PNG pixels exactly (image exports) or
  are within the PSNR the export states for that feature (video exports, decoded by lerobot's
  own video backend, torchcodec or PyAV);
- `item["task"]` is the session's instruction, and the frame's subtask is where the release
  keeps it (the active `language_persistent` row for 0.6+, `annotation.human.subtask` before);
- a torch DataLoader batch (with lerobot-train's collate) has the declared shapes;
- the statistics pass lerobot's own aggregation (its shape and type checks), and for v2.1 the
  per-episode statistics aggregate to what the export's stats.json says.

Exits 1 on any mismatch.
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


def psnr(a, b):
    mse = np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--export", required=True, type=Path)
    ap.add_argument("--dataset", required=True, type=Path)
    ap.add_argument("--video-backend", choices=["torchcodec", "pyav"],
                    help="lerobot's video decoder (default: lerobot's own choice, torchcodec when installed)")
    args = ap.parse_args()

    import lerobot
    import torch

    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        from lerobot.datasets.compute_stats import aggregate_stats
    except ImportError:  # 0.3.x
        from lerobot.common.datasets.lerobot_dataset import LeRobotDataset
        from lerobot.common.datasets.compute_stats import aggregate_stats

    info = json.loads((args.export / "meta/info.json").read_text())
    splits = json.loads((args.export / "meta/splits.json").read_text())
    gz = json.loads((args.export / "meta/gazeline.json").read_text())
    av = gz["gaze_names"] == "av-aloha"
    cams = [k for k, f in info["features"].items() if f["dtype"] in ("image", "video")]
    video = any(info["features"][k]["dtype"] == "video" for k in cams)
    stated = gz.get("video", {}).get("features", {})

    kw = {"video_backend": args.video_backend} if args.video_backend else {}
    ds = LeRobotDataset("gazeline/check", root=args.export, **kw)
    version = getattr(lerobot, "__version__", "?")
    print(f"lerobot {version}: codebase_version {info['codebase_version']}, "
          f"{ds.num_episodes} episodes, {ds.num_frames} frames, fps {ds.fps}, cameras "
          f"{'video (' + str(getattr(ds, 'video_backend', '?')) + ')' if video else 'image'}, gaze {gz['gaze_names']}, subtasks in {gz['subtasks_in']}")

    failures = []

    def check(name, ok, detail=""):
        if not ok:
            failures.append(f"{name} {detail}")
        return ok

    def bounds(ep):
        if hasattr(ds, "episode_data_index"):  # 0.3.x
            return int(ds.episode_data_index["from"][ep]), int(ds.episode_data_index["to"][ep])
        e = ds.meta.episodes[ep]
        return int(e["dataset_from_index"]), int(e["dataset_to_index"])

    tasks_by_index = None
    if hasattr(ds.meta, "tasks"):
        t = ds.meta.tasks
        if isinstance(t, dict):  # 0.3.x: {index: task}
            tasks_by_index = {int(k): v for k, v in t.items()}
        else:  # pandas DataFrame indexed by task
            tasks_by_index = {int(r.task_index): idx for idx, r in t.iterrows()}

    worst_psnr = {}
    n = ds.num_episodes
    for ep in sorted({0, n - 1}):
        ep_id = splits["episodes"][ep]["episode_id"]
        src_path = args.dataset / "episodes" / f"{ep_id}.parquet"
        meta = json.loads(pq.read_schema(src_path).metadata[b"gazeline"])
        source = pq.read_table(src_path).to_pylist()
        width, height = meta["width_px"], meta["height_px"]
        lo, hi = bounds(ep)
        for idx in (lo, hi - 1):
            item = ds[idx]
            fi = int(item["frame_index"])
            src = source[fi]
            where = f"episode {ep} frame {fi}"

            def same(name, got, want, atol=0.0):
                got = np.asarray(got, dtype=np.float64).ravel()
                want = np.asarray(want, dtype=np.float64).ravel()
                ok = got.shape == want.shape and np.allclose(got, want, atol=atol, rtol=0)
                return check(f"{where}: {name}", ok, f"lerobot {got} source {want}")

            same("state", item["observation.state"].numpy(), src["state"])
            same("action", item["action"].numpy(), src["action"])
            same("timestamp", [float(item["timestamp"])], [fi / ds.fps], atol=1e-6)
            g = src["gaze_left_px"]
            if av:
                if g is not None:
                    same("left_eye", item["left_eye"].numpy(),
                         [g[0] / width * 2 - 1, g[1] / height * 2 - 1], atol=1e-6)
                check(f"{where}: left_eye in [-1, 1]",
                      bool(np.all(np.abs(item["left_eye"].numpy()) <= 1.0)))
            else:
                same("gaze.valid", [bool(item["gaze.valid"])], [g is not None])
                if g is not None:
                    same("gaze.left_px", item["gaze.left_px"].numpy(), g)
                    same("gaze.left_norm", item["gaze.left_norm"].numpy(),
                         [g[0] / width * 2 - 1, g[1] / height * 2 - 1], atol=1e-6)
            for key, col in zip(cams, ("image_left", "image_right")):
                got = np.round(item[key].numpy() * 255.0)  # CHW
                want = np.asarray(Image.open(io.BytesIO(src[col])).convert("RGB")).transpose(2, 0, 1)
                if video:
                    p = psnr(got, want)
                    worst_psnr[key] = min(worst_psnr.get(key, float("inf")), p)
                    floor = stated[key]["min_frame_psnr_db"] - 0.5
                    check(f"{where}: {key} PSNR", p >= floor,
                          f"{p:.2f} dB < {floor:.2f} dB (stated worst frame minus 0.5)")
                else:
                    same(key, got, want)
            task = item.get("task")
            check(f"{where}: task", task == meta["instruction"],
                  f"{task!r} != instruction {meta['instruction']!r}")
            if "language_persistent" in item:
                rows = [r for r in item["language_persistent"] if r["style"] == "subtask"]
                active = [r for r in rows if r["timestamp"] <= float(item["timestamp"])]
                sub = max(active, key=lambda r: r["timestamp"])["content"] if active else None
            else:
                sub = tasks_by_index[int(item["annotation.human.subtask"])]
            check(f"{where}: subtask", sub == src["subtask"], f"{sub!r} != {src['subtask']!r}")
            print(f"  {where} ({ep_id}, {splits['episodes'][ep]['split']}): task {task!r}, subtask {sub!r}")

    # lerobot-train's own choice: its language-aware collate when the dataset has language
    # columns (lists of rows with nulls, which torch's default collate refuses).
    collate = None
    if getattr(ds.meta, "has_language_columns", False):
        from lerobot.utils.collate import lerobot_collate_fn as collate
    loader = torch.utils.data.DataLoader(ds, batch_size=4, shuffle=False, num_workers=0, collate_fn=collate)
    batch = next(iter(loader))
    shapes = {k: tuple(v.shape) for k, v in batch.items() if hasattr(v, "shape")}
    check("batch observation.state", shapes["observation.state"] == (4, 10), str(shapes))
    for key in cams:
        check(f"batch {key}", shapes[key] == (4, 3, height, width), str(shapes[key]))
    check("batch task", len(batch["task"]) == 4 and batch["task"][0] == meta["instruction"])
    print(f"  DataLoader batch: state {shapes['observation.state']}, {cams[0]} {shapes[cams[0]]}, "
          f"task[0] {batch['task'][0][:40]!r}...")

    # lerobot's own statistics aggregation (asserts types and shapes per feature).
    stats = ds.meta.stats
    agg = aggregate_stats([stats, stats])
    check("aggregate_stats", np.allclose(agg["observation.state"]["mean"], stats["observation.state"]["mean"]))
    if hasattr(ds.meta, "episodes_stats") and ds.meta.episodes_stats:  # v2.1
        per = aggregate_stats(list(ds.meta.episodes_stats.values()))
        want = json.loads((args.export / "meta/stats.json").read_text())
        for key in ("observation.state", "action", cams[0]):
            check(f"episodes_stats -> {key} mean",
                  np.allclose(np.asarray(per[key]["mean"]).ravel(), np.asarray(want[key]["mean"]).ravel(), atol=1e-9))
    print(f"  stats: {len(stats)} features pass aggregate_stats"
          + (f"; decoded video PSNR (worst compared frame): "
             + ", ".join(f"{k} {v:.2f} dB (stated {stated[k]['psnr_db']:.2f} overall)" for k, v in worst_psnr.items())
             if video else ""))
    if failures:
        print(f"FAILED: {len(failures)} mismatches")
        for f in failures:
            print("  " + f)
        return 1
    print("OK: all compared values match")
    return 0


if __name__ == "__main__":
    sys.exit(main())
