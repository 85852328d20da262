"""Checks the MCAPs of a gazeline dataset with libraries that are not gazeline.

The Python `mcap` reader (with `mcap-ros2-support`'s CDR decoder, which decodes each message
from the `ros2msg` schema text the file carries) reads every episode MCAP twice: record by
record without the index (`NonSeekingReader`, CRCs checked) and through the summary's index
(`SeekingReader`). Then, per episode:

  - every message decodes; per-topic counts agree between the two passes, the summary's
    statistics, `reports/<id>.json` (`mcap_messages`, each stream's `written_to_mcap`) and the
    frame table (one `/episode/*` message per Parquet row, read with pyarrow);
  - `log_time == publish_time == header.stamp` for every message with a header;
  - `/episode/state`, `/episode/action`, `/episode/gaze`, `/episode/subtask` equal the Parquet
    row of their frame, and each row's `image_left` / `image_right` bytes equal the
    CompressedImage message stamped at that row's `t_camera_session_s`;
  - the `session.toml` attachment is the session's file, byte for byte (with --sessions);
  - with --sessions, the raw topics against the session's own files read here by pandas /
    gzip+json / rosbags (not by gazeline): RTDE `actual_q_*` and `actual_TCP_pose_*` rows,
    Tobii G3 gaze lines, a ROS 2 bag's JointState positions by joint name.

Usage (after `cargo build`, or the `cargo test` that builds target/debug/gazeline):

    target/debug/gazeline ingest sample_logs --out /tmp/ds -q
    python3 tests/oracles/check_mcap.py /tmp/ds --sessions sample_logs

Needs: pip install mcap mcap-ros2-support pyarrow pandas rosbags
Prints one line per episode and `N passed, 0 failed`; exits 1 on any failure.
"""

import argparse
import gzip
import io
import json
import math
import pathlib
import sys
import tomllib

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from mcap.reader import NonSeekingReader, SeekingReader
from mcap_ros2.decoder import DecoderFactory

EPISODE_TOPICS = ["/episode/state", "/episode/action", "/episode/gaze", "/episode/subtask"]
UR_JOINTS = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
]


class Failure(Exception):
    pass


def expect(cond, what):
    if not cond:
        raise Failure(what)


def ns_of(t_s, t_origin_s):
    """gazeline's stamp rule (docs: log_time = t_session - t_origin, integer ns)."""
    return max(0, round((t_s - t_origin_s) * 1e9))


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def session_from_device(clock, t_device):
    """`t_session = offset_s + t_device * (1 + drift_ppm * 1e-6)` (docs/session-format.md)."""
    clock = clock or {}
    return clock.get("offset_s", 0.0) + t_device * (1.0 + clock.get("drift_ppm", 0.0) * 1e-6)


def rotvec_to_quat(r):
    """Rotation vector (axis * angle, rad) to (x, y, z, w), written out here, not taken from gazeline."""
    theta = math.sqrt(sum(v * v for v in r))
    if theta < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    s = math.sin(theta / 2) / theta
    return np.array([r[0] * s, r[1] * s, r[2] * s, math.cos(theta / 2)])


def same_rotation(q1, q2, tol):
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < tol


def read_all(path):
    """Every message, decoded, in file order, without the index; CRCs validated."""
    decoder = DecoderFactory()
    decoders = {}
    out = []
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            expect(channel.message_encoding == "cdr", f"{channel.topic}: encoding {channel.message_encoding}")
            expect(schema.encoding == "ros2msg", f"{schema.name}: schema encoding {schema.encoding}")
            dec = decoders.get(schema.id)
            if dec is None:
                dec = decoders[schema.id] = decoder.decoder_for("cdr", schema)
            out.append((channel.topic, message, dec(message.data)))
    return out


def indexed_counts(path):
    """Per-topic counts through the summary section's indexes, and the summary's statistics."""
    counts = {}
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        expect(reader.get_header().profile == "ros2", "header profile is not ros2")
        summary = reader.get_summary()
        expect(summary is not None, "no summary section")
        for _, channel, _, _ in reader.iter_decoded_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        stats = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return counts, stats, attachments, metadata


def image_size(data):
    """(width, height) from a PNG's IHDR or a JPEG's SOF marker, read here by hand."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    i = 2
    while i + 9 < len(data) and data[:2] == b"\xff\xd8":
        if data[i] != 0xFF:
            return None
        marker, length = data[i + 1], int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2):
            return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(data[i + 5 : i + 7], "big")
        i += 2 + length
    return None


def check_episode(ds, entry, sessions, width_px, height_px):
    ep_id = entry["id"]
    mcap_path = ds / entry["mcap"]
    report = json.loads((ds / entry["report"]).read_text())
    table = pq.read_table(ds / entry["parquet"]).to_pylist()
    expect(len(table) == entry["frames"], f"parquet has {len(table)} rows, entry says {entry['frames']}")

    messages = read_all(mcap_path)
    counts = {}
    for topic, _, _ in messages:
        counts[topic] = counts.get(topic, 0) + 1
    idx_counts, stats, attachments, metadata = indexed_counts(mcap_path)
    expect(idx_counts == counts, f"indexed counts {idx_counts} != streamed {counts}")
    expect(stats == counts, f"summary statistics {stats} != streamed {counts}")
    expect(report["mcap_messages"] == counts, f"report mcap_messages {report['mcap_messages']} != {counts}")
    for topic in EPISODE_TOPICS:
        expect(counts.get(topic, 0) == len(table), f"{topic}: {counts.get(topic, 0)} messages, {len(table)} frames")
    streams = report["streams"]
    raw_topics = {
        "camera": ["/camera/left/image/compressed", "/camera/right/image/compressed"],
        "gaze": ["/gaze/raw"],
        "robot": ["/robot/joint_states", "/robot/tcp_pose"],
    }
    for stream, topics in raw_topics.items():
        for topic in topics:
            expect(
                counts.get(topic, 0) == streams[stream]["written_to_mcap"],
                f"{topic}: {counts.get(topic, 0)} messages, {stream} written_to_mcap {streams[stream]['written_to_mcap']}",
            )
            expect(streams[stream]["written_to_mcap"] == streams[stream]["kept"], f"{stream}: kept != written")
    if "gripper" in streams:
        expect(counts.get("/robot/gripper_raw", 0) == streams["gripper"]["written_to_mcap"], "gripper_raw count")

    # Clocks: one stamp per message.
    for topic, m, d in messages:
        expect(m.log_time == m.publish_time, f"{topic}: log_time {m.log_time} != publish_time {m.publish_time}")
        header = getattr(d, "header", None)
        if header is not None:
            expect(stamp_ns(header) == m.log_time, f"{topic}: header.stamp {stamp_ns(header)} != log_time {m.log_time}")

    ep_meta = metadata["episode"]
    t_origin_s = float(ep_meta["t_origin_s"])
    expect(int(ep_meta["frames"]) == len(table), "episode metadata frames")
    by_topic = {}
    for topic, m, d in messages:
        by_topic.setdefault(topic, []).append((m, d))

    # The episode streams against the frame table, frame by frame.
    state = by_topic.get("/episode/state", [])
    action = by_topic.get("/episode/action", [])
    gaze = by_topic.get("/episode/gaze", [])
    subtask = by_topic.get("/episode/subtask", [])
    images = {
        side: {m.log_time: m_d for m_d in by_topic.get(f"/camera/{side}/image/compressed", []) for m in [m_d[0]]}
        for side in ["left", "right"]
    }
    for i, row in enumerate(table):
        expect(row["frame_index"] == i, f"frame {i}: frame_index {row['frame_index']}")
        t_ns = ns_of(row["t_session_s"], t_origin_s)
        for topic, msgs, key in [("/episode/state", state, "state"), ("/episode/action", action, "action")]:
            m, d = msgs[i]
            expect(abs(m.log_time - t_ns) <= 1, f"{topic} {i}: log_time {m.log_time}, frame at {t_ns}")
            # The MCAP holds the f32 values as f64: equal to the f32 exactly.
            expect(np.array_equal(np.float32(d.position), np.float32(row[key])), f"{topic} {i}: {d.position} vs {row[key]}")
            expect(len(d.name) == 10, f"{topic} {i}: {len(d.name)} names")
        g = gaze[i][1].point
        if row["gaze_left_px"] is None:
            expect(math.isnan(g.x) and math.isnan(g.y), f"/episode/gaze {i}: invalid frame but ({g.x}, {g.y})")
        else:
            expect([np.float32(g.x), np.float32(g.y)] == [np.float32(v) for v in row["gaze_left_px"]], f"/episode/gaze {i}")
        expect(subtask[i][1].data == (row["subtask"] or ""), f"/episode/subtask {i}: {subtask[i][1].data!r} vs {row['subtask']!r}")
        # The frame's images: the messages stamped at its camera frame's capture time.
        cam_ns = ns_of(row["t_camera_session_s"], t_origin_s)
        left = images["left"].get(cam_ns)
        expect(left is not None, f"frame {i}: no left image at {cam_ns} ns")
        if report["sync"]["frames_resized"] == 0:
            # Stored as recorded: the very bytes of the camera's message.
            expect(left[1].data == row["image_left"], f"frame {i}: left image bytes differ from the Parquet")
            rights = [md for md in images["right"].values() if md[1].data == row["image_right"]]
            expect(len(rights) >= 1, f"frame {i}: no right image message has the Parquet's bytes")
        else:
            # Resized to the dataset's size (and re-encoded): check the size the file declares.
            for key in ["image_left", "image_right"]:
                dims = image_size(row[key])
                expect(dims == (width_px, height_px), f"frame {i}: {key} is {dims}, dataset says {(width_px, height_px)}")

    if sessions is not None:
        check_raw(ep_id, sessions / pathlib.Path(report["session_dir"]).name, by_topic, attachments, t_origin_s, streams)
    return counts


def check_raw(ep_id, session, by_topic, attachments, t_origin_s, streams):
    """The raw topics against the session's own files, read here without gazeline."""
    toml_bytes = (session / "session.toml").read_bytes()
    expect(attachments.get("session.toml") == toml_bytes, "session.toml attachment differs from the file")
    cfg = tomllib.loads(toml_bytes.decode())
    robot = cfg["robot"]
    joints = by_topic.get("/robot/joint_states", [])
    poses = by_topic.get("/robot/tcp_pose", [])
    if robot["format"] == "rtde_csv" and not streams["robot"]["dropped"]:
        df = pd.read_csv(session / robot["file"], sep=r"\s+")
        expect(len(df) == len(joints), f"robot: {len(df)} rows in the CSV (pandas), {len(joints)} joint_states")
        has_q = all(f"actual_q_{j}" in df for j in range(6))
        pose = df[[f"actual_TCP_pose_{j}" for j in range(6)]].to_numpy()
        grip = robot.get("gripper", {})
        grip_col = grip.get("column") if "file" not in grip else None
        for k, ((m, js), (_, ps)) in enumerate(zip(joints, poses)):
            names = list(js.name)
            if has_q:
                q = df[[f"actual_q_{j}" for j in range(6)]].to_numpy()[k]
                expect(names[:6] == UR_JOINTS, f"joint_states {k}: names {names}")
                expect(np.array_equal(np.array(js.position[:6]), q), f"joint_states {k}: {js.position[:6]} vs CSV {q}")
            if grip_col in df:
                # Closure = (raw - open_raw) / (closed_raw - open_raw), clamped to [0, 1].
                lo, hi = grip.get("open_raw", 0.0), grip.get("closed_raw", 255.0)
                want = min(1.0, max(0.0, (df[grip_col][k] - lo) / (hi - lo)))
                expect("gripper" in names, f"joint_states {k}: no gripper joint in {names}")
                got = js.position[names.index("gripper")]
                expect(abs(got - want) < 1e-12, f"joint_states {k}: gripper {got} vs CSV {want}")
            p = ps.pose.position
            expect(np.array_equal([p.x, p.y, p.z], pose[k, :3]), f"tcp_pose {k}: position vs CSV")
            o = ps.pose.orientation
            expect(same_rotation(np.array([o.x, o.y, o.z, o.w]), rotvec_to_quat(pose[k, 3:]), 1e-12), f"tcp_pose {k}: rotation vs CSV rotvec")
            t = session_from_device(robot.get("clock"), df["timestamp"][k])
            expect(abs(m.log_time - ns_of(t, t_origin_s)) <= 2, f"joint_states {k}: stamp {m.log_time} vs CSV {t}")
    if robot["format"] == "ros2_bag":
        check_bag_joints(session / robot["file"], robot.get("topic", "/joint_states"), joints)
    gaze = cfg["gaze"]
    raw = by_topic.get("/gaze/raw", [])
    if gaze["format"] == "tobii_g3" and not streams["gaze"]["dropped"]:
        data = (session / gaze["file"]).read_bytes()
        if data[:2] == b"\x1f\x8b":
            data = gzip.decompress(data)
        lines = [json.loads(line) for line in data.decode().splitlines() if line.strip()]
        lines = [line for line in lines if line.get("type") == "gaze"]
        expect(len(lines) == len(raw), f"gaze: {len(lines)} G3 gaze lines, {len(raw)} /gaze/raw")
        w = cfg["camera"]["intrinsics"]["width_px"]
        h = cfg["camera"]["intrinsics"]["height_px"]
        for k, (line, (m, ps)) in enumerate(zip(lines, raw)):
            g2 = line["data"].get("gaze2d")
            if g2 is None:
                expect(math.isnan(ps.point.x), f"gaze {k}: lost sample but a point")
            else:
                expect(abs(ps.point.x - g2[0] * w) < 1e-9 and abs(ps.point.y - g2[1] * h) < 1e-9, f"gaze {k}: {ps.point} vs gaze2d {g2}")
            t = session_from_device(gaze.get("clock"), line["timestamp"])
            expect(abs(m.log_time - ns_of(t, t_origin_s)) <= 2, f"gaze {k}: stamp {m.log_time} vs G3 {t}")


def check_bag_joints(bag, topic, joints):
    """A ROS 2 bag's JointState positions, read with the rosbags reader, mapped by name."""
    from rosbags.highlevel import AnyReader

    with AnyReader([pathlib.Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        rows = []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            by_name = dict(zip(msg.name, msg.position))
            rows.append([by_name.get(n, math.nan) for n in UR_JOINTS])
    finite = [r for r in rows if all(math.isfinite(v) for v in r)]
    expect(len(finite) == len(joints), f"bag: {len(finite)} finite JointState messages (rosbags), {len(joints)} joint_states")
    for k, (want, (_, js)) in enumerate(zip(finite, joints)):
        expect(np.array_equal(np.array(js.position[:6]), np.array(want)), f"joint_states {k}: {js.position[:6]} vs bag {want}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=pathlib.Path)
    ap.add_argument("--sessions", type=pathlib.Path, help="the folder ingest read, for the raw-file checks")
    args = ap.parse_args()
    manifest = json.loads((args.dataset / "dataset.json").read_text())
    entries = [json.loads(p.read_text()) for p in sorted((args.dataset / "episodes").glob("*.json"))]
    passed = failed = 0
    if not entries:
        print(f"{args.dataset}: no episodes")
        failed += 1
    for entry in entries:
        try:
            counts = check_episode(args.dataset, entry, args.sessions, manifest["width_px"], manifest["height_px"])
            print(f"ok   {entry['id']}: {sum(counts.values())} messages on {len(counts)} topics decoded")
            passed += 1
        except Failure as e:
            print(f"FAIL {entry['id']}: {e}")
            failed += 1
    expect_frames = sum(e["frames"] for e in entries)
    if manifest.get("frames", expect_frames) != expect_frames:
        print(f"FAIL dataset.json frames {manifest.get('frames')} != {expect_frames}")
        failed += 1
    print(f"{passed} passed, {failed} failed")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
