//! Writing an episode MCAP from its [`Plan`]: the metadata records and attachments first, then
//! one channel per stream (schemas shared by type) and every planned message in log-time order.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::records::{MessageHeader, Metadata};
use mcap::Attachment;

use super::plan::{Kind, Plan};
use super::{
    put_labels, write_options, EpisodeMeta, McapWriteStats, ATTACHMENT_ANNOTATIONS_TOML,
    ATTACHMENT_SESSION_TOML, MEDIA_TYPE_TOML, METADATA_EPISODE, OFFERED_QOS_PROFILES,
};
use crate::ros2::msgs::{
    CompressedImage, Float64MultiArray, ImageAnnotations, JointState, PointStamped, PoseStamped,
    StringMsg,
};
use crate::ros2::{RosMessage, MESSAGE_ENCODING, SCHEMA_ENCODING};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_session::config::DisplayedImage;
use gazeline_session::episode::Episode;
use gazeline_session::Session;

struct Channels {
    ids: BTreeMap<Kind, u16>,
    seq: BTreeMap<Kind, u32>,
}

/// Write `episode` and the raw streams of `session` to `path` (atomically).
pub fn write_episode(
    path: &Path,
    session: &Session,
    episode: &Episode,
    meta: &EpisodeMeta,
) -> Result<McapWriteStats> {
    let plan = Plan::new(session, episode)?;
    let mut stats = McapWriteStats {
        t_origin_s: plan.t_origin_s,
        ..Default::default()
    };
    write_atomic(path, |out| {
        let mcap_err = |e: mcap::McapError| Error::invalid(path, format!("writing MCAP: {e}"));
        let mut w = write_options("ros2", &format!("gazeline {}", env!("CARGO_PKG_VERSION")))
            .create(out)
            .map_err(mcap_err)?;

        for record in metadata_records(episode, meta, &plan) {
            w.write_metadata(&record).map_err(mcap_err)?;
        }
        let attachments = std::iter::once((ATTACHMENT_SESSION_TOML, &meta.session_toml)).chain(
            meta.annotations_toml
                .as_ref()
                .map(|text| (ATTACHMENT_ANNOTATIONS_TOML, text)),
        );
        for (name, text) in attachments {
            w.attach(&Attachment {
                log_time: 0,
                create_time: 0,
                name: name.into(),
                media_type: MEDIA_TYPE_TOML.into(),
                data: std::borrow::Cow::Borrowed(text.as_bytes()),
            })
            .map_err(mcap_err)?;
        }

        let mut channels = register_channels(&mut w, &plan).map_err(mcap_err)?;
        for (kind, _) in channels.ids.iter() {
            stats
                .messages_per_topic
                .insert(plan.topic(*kind).to_string(), 0);
        }
        let mut overlay_dims: Option<(u32, [u32; 2])> = None;
        for item in &plan.items {
            let payload = plan.payload(item, &mut overlay_dims)?;
            let (Some(&channel_id), Some(seq)) = (
                channels.ids.get(&item.kind),
                channels.seq.get_mut(&item.kind),
            ) else {
                unreachable!("every planned kind has a channel");
            };
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: *seq,
                    log_time: item.log_time_ns,
                    publish_time: item.log_time_ns,
                },
                &payload,
            )
            .map_err(mcap_err)?;
            *seq += 1;
            *stats
                .messages_per_topic
                .entry(plan.topic(item.kind).to_string())
                .or_insert(0) += 1;
        }
        w.finish().map_err(mcap_err)?;
        Ok(())
    })?;
    stats.messages = plan.items.len() as u64;
    stats.log_time_range_ns = plan
        .items
        .first()
        .zip(plan.items.last())
        .map(|(a, b)| (a.log_time_ns, b.log_time_ns));
    stats.file_bytes = std::fs::metadata(path).at(path)?.len();
    Ok(stats)
}

fn register_channels<W: std::io::Write + std::io::Seek>(
    w: &mut mcap::Writer<W>,
    plan: &Plan<'_>,
) -> mcap::McapResult<Channels> {
    let mut kinds: Vec<Kind> = plan.items.iter().map(|i| i.kind).collect();
    kinds.sort();
    kinds.dedup();
    // Streams that exist in the session get a channel even when they are empty (a stereo
    // camera with zero frames is worth seeing as such).
    for k in plan.always_present_kinds() {
        if !kinds.contains(&k) {
            kinds.push(k);
        }
    }
    kinds.sort();
    let mut schema_ids: BTreeMap<&'static str, u16> = BTreeMap::new();
    let mut ids = BTreeMap::new();
    let mut qos = BTreeMap::new();
    qos.insert(
        "offered_qos_profiles".to_string(),
        OFFERED_QOS_PROFILES.to_string(),
    );
    for kind in kinds {
        let (type_name, text) = schema_of(kind);
        let schema_id = match schema_ids.get(type_name) {
            Some(id) => *id,
            None => {
                let id = w.add_schema(type_name, SCHEMA_ENCODING, text.as_bytes())?;
                schema_ids.insert(type_name, id);
                id
            }
        };
        let channel_id = w.add_channel(schema_id, plan.topic(kind), MESSAGE_ENCODING, &qos)?;
        ids.insert(kind, channel_id);
    }
    let seq = ids.keys().map(|k| (*k, 0u32)).collect();
    Ok(Channels { ids, seq })
}

fn schema_of(kind: Kind) -> (&'static str, String) {
    fn s<T: RosMessage>() -> (&'static str, String) {
        (T::TYPE_NAME, T::schema_text())
    }
    match kind {
        Kind::ImageLeft | Kind::ImageRight => s::<CompressedImage>(),
        Kind::Overlay => s::<ImageAnnotations>(),
        Kind::JointStates | Kind::State | Kind::Action => s::<JointState>(),
        Kind::TcpPose => s::<PoseStamped>(),
        Kind::GripperRaw | Kind::Staleness => s::<Float64MultiArray>(),
        Kind::GazeRaw | Kind::GazeRawRight | Kind::EpisodeGaze => s::<PointStamped>(),
        Kind::Subtask => s::<StringMsg>(),
    }
}

fn metadata_records(episode: &Episode, meta: &EpisodeMeta, plan: &Plan<'_>) -> Vec<Metadata> {
    let mut ep = BTreeMap::new();
    let mut put = |k: &str, v: String| {
        ep.insert(k.to_string(), v);
    };
    put("id", episode.id.clone());
    put("session_id", episode.session_id.clone());
    put("task", episode.task.clone());
    if let Some(instr) = &episode.instruction {
        put("instruction", instr.clone());
    }
    put("fps", episode.fps.to_string());
    put("frames", episode.frames.len().to_string());
    put("width_px", episode.width_px.to_string());
    put("height_px", episode.height_px.to_string());
    put(
        "image_encoding",
        episode.image_encoding.as_str().to_string(),
    );
    put("t0_session_s", fmt_f64(episode.t0_session_s));
    put("t_origin_s", fmt_f64(plan.t_origin_s));
    put(
        "gaze_image",
        match plan.gaze_eye {
            DisplayedImage::Left => "left",
            DisplayedImage::Right => "right",
        }
        .to_string(),
    );
    put(
        "last_action_is_pad",
        episode
            .frames
            .last()
            .map(|f| f.action_is_pad)
            .unwrap_or(false)
            .to_string(),
    );
    put("gazeline_version", meta.gazeline_version.clone());
    put_labels(&mut ep, episode, meta.split);

    let hashes = meta
        .source_files
        .iter()
        .map(|f| (f.path.clone(), f.sha256.clone()))
        .collect();
    let sizes = meta
        .source_files
        .iter()
        .map(|f| (f.path.clone(), f.bytes.to_string()))
        .collect();
    vec![
        Metadata {
            name: METADATA_EPISODE.into(),
            metadata: ep,
        },
        Metadata {
            name: "source_files".into(),
            metadata: hashes,
        },
        Metadata {
            name: "source_file_sizes".into(),
            metadata: sizes,
        },
    ]
}

/// Shortest text that parses back to the same f64 (Rust's `Display` for floats).
fn fmt_f64(x: f64) -> String {
    format!("{x}")
}
