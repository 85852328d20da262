//! `relabel`: the streaming rewrite of an episode MCAP after segmentation or the split, which
//! changes the `/episode/subtask` messages and the labels of the `episode` record and copies
//! every other record through ([`RelabelCopy`]), so the result is what the writer would write.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::records::MessageHeader;
use mcap::Attachment;

use super::records::for_each_record;
use super::{
    put_labels, subtask_name, write_options, McapWriteStats, METADATA_EPISODE, TOPIC_SUBTASK,
};
use crate::ros2::msgs::StringMsg;
use crate::ros2::RosMessage;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_session::episode::Episode;

/// Rewrite the episode MCAP at `path` (atomically) so that its `/episode/subtask` messages and
/// the `split`, `subtask_names` and `subtasks` of its `episode` metadata follow `episode` and
/// `split`; every other record stays as it is (header, schemas and channels with their ids and
/// metadata, every other message with its times and sequence number, the other metadata, the
/// attachments).
///
/// The file is streamed (one chunk in memory at a time) and written with the same writer
/// settings, in the same record order, as [`write_episode`](super::write_episode); so the
/// result is byte-identical to what `write_episode` writes for the same session with these
/// labels (as long as the same gazeline version wrote the original: the header's `library` is
/// kept as it is).
///
/// `episode` must be the episode the file was written from: the frame count and id must match,
/// and subtask message `k` (its sequence number) gets the label of frame `k`.
pub fn relabel(
    path: &Path,
    episode: &Episode,
    split: Option<gazeline_session::Split>,
) -> Result<McapWriteStats> {
    use mcap::records::Record;

    let mut stats = McapWriteStats::default();
    write_atomic(path, |out| {
        // The writer starts at the header record and takes the output with it.
        let mut out = Some(out);
        let mut writer = None;
        let mut copy = RelabelCopy {
            path,
            episode,
            split,
            topics: BTreeMap::new(),
            subtask_messages: 0,
            episode_records: 0,
            in_summary: false,
            stats: &mut stats,
        };
        for_each_record(path, |record| {
            if copy.in_summary {
                // Repeated schemas and channels, statistics, indexes: the writer makes its own.
                return Ok(());
            }
            if let Record::Header(h) = &record {
                let Some(out) = out.take() else {
                    return Err(Error::invalid(path, "a second MCAP header record"));
                };
                writer = Some(
                    write_options(&h.profile, &h.library)
                        .create(out)
                        .map_err(|e| relabel_error(path, e))?,
                );
                return Ok(());
            }
            let Some(w) = writer.as_mut() else {
                return Err(Error::invalid(path, "records before the MCAP header"));
            };
            copy.record(w, record)
        })?;
        copy.check_counts()?;
        let Some(mut w) = writer else {
            return Err(Error::invalid(path, "no MCAP header record"));
        };
        w.finish().map_err(|e| relabel_error(path, e))?;
        Ok(())
    })?;
    stats.file_bytes = std::fs::metadata(path).at(path)?.len();
    Ok(stats)
}

/// A writer error while relabelling, naming the file.
fn relabel_error(path: &Path, e: mcap::McapError) -> Error {
    Error::invalid(path, format!("relabelling MCAP: {e}"))
}

/// What [`relabel`] keeps while the records after the header stream through its writer.
struct RelabelCopy<'a> {
    path: &'a Path,
    episode: &'a Episode,
    split: Option<gazeline_session::Split>,
    /// Channel id to topic, for the messages.
    topics: BTreeMap<u16, String>,
    subtask_messages: usize,
    episode_records: usize,
    /// Past the data end: the rest is the summary, which the writer makes itself.
    in_summary: bool,
    stats: &'a mut McapWriteStats,
}

impl RelabelCopy<'_> {
    /// Copy one record to `w`: the `episode` metadata with the new labels, every other
    /// record as it is (the writer makes its own chunk framing and indexes).
    fn record<W: std::io::Write + std::io::Seek>(
        &mut self,
        w: &mut mcap::Writer<W>,
        record: mcap::records::Record<'_>,
    ) -> Result<()> {
        use mcap::records::Record;
        let path = self.path;
        let mcap_err = |e| relabel_error(path, e);
        match record {
            Record::Metadata(mut m) => {
                if m.name == METADATA_EPISODE {
                    self.episode_records += 1;
                    check_same_episode(path, &m.metadata, self.episode)?;
                    put_labels(&mut m.metadata, self.episode, self.split);
                    if let Some(t) = m.metadata.get("t_origin_s") {
                        self.stats.t_origin_s = t.parse().unwrap_or(0.0);
                    }
                }
                w.write_metadata(&m).map_err(mcap_err)?;
            }
            Record::Attachment { header, data, .. } => {
                w.attach(&Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(mcap_err)?;
            }
            Record::Schema { header, data } => {
                w.add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                    .map_err(mcap_err)?;
            }
            Record::Channel(c) => {
                w.add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )
                .map_err(mcap_err)?;
                self.stats
                    .messages_per_topic
                    .entry(c.topic.clone())
                    .or_insert(0);
                self.topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => self.message(w, &header, &data)?,
            Record::DataEnd(_) => self.in_summary = true,
            // Chunk framing, message indexes: the writer makes its own.
            _ => {}
        }
        Ok(())
    }

    /// Copy one message: a subtask message gets the label of the frame its sequence number
    /// names, every other message keeps its bytes.
    fn message<W: std::io::Write + std::io::Seek>(
        &mut self,
        w: &mut mcap::Writer<W>,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<()> {
        let (path, episode) = (self.path, self.episode);
        let mcap_err = |e| relabel_error(path, e);
        let topic = self.topics.get(&header.channel_id).ok_or_else(|| {
            Error::invalid(
                path,
                format!(
                    "message {} refers to unknown channel {}",
                    header.sequence, header.channel_id
                ),
            )
        })?;
        if topic == TOPIC_SUBTASK {
            let frame = episode
                .frames
                .get(header.sequence as usize)
                .ok_or_else(|| {
                    Error::invalid(
                        path,
                        format!(
                            "{TOPIC_SUBTASK} message {} has no frame in episode {:?} ({} frames)",
                            header.sequence,
                            episode.id,
                            episode.frames.len()
                        ),
                    )
                })?;
            let payload = StringMsg {
                data: subtask_name(episode, frame.subtask_index),
            }
            .encode();
            w.write_to_known_channel(header, &payload)
                .map_err(mcap_err)?;
            self.subtask_messages += 1;
        } else {
            w.write_to_known_channel(header, data).map_err(mcap_err)?;
        }
        let stats = &mut *self.stats;
        *stats.messages_per_topic.entry(topic.clone()).or_insert(0) += 1;
        stats.messages += 1;
        let t = header.log_time;
        stats.log_time_range_ns = Some(match stats.log_time_range_ns {
            None => (t, t),
            Some((a, b)) => (a.min(t), b.max(t)),
        });
        Ok(())
    }

    /// The file held exactly one `episode` record and one subtask message per frame.
    fn check_counts(&self) -> Result<()> {
        let (path, episode) = (self.path, self.episode);
        if self.episode_records != 1 {
            return Err(Error::invalid(
                path,
                format!(
                    "expected one `{METADATA_EPISODE}` metadata record, found {}",
                    self.episode_records
                ),
            ));
        }
        if self.subtask_messages != episode.frames.len() {
            return Err(Error::invalid(
                path,
                format!(
                    "{} {TOPIC_SUBTASK} messages for the {} frames of episode {:?}",
                    self.subtask_messages,
                    episode.frames.len(),
                    episode.id
                ),
            ));
        }
        Ok(())
    }
}

/// The `episode` record must describe `episode` (a relabel with another episode's frames
/// would silently mislabel the file).
fn check_same_episode(
    path: &Path,
    recorded: &BTreeMap<String, String>,
    episode: &Episode,
) -> Result<()> {
    let frames = episode.frames.len().to_string();
    for (key, expected) in [("id", &episode.id), ("frames", &frames)] {
        let found = recorded.get(key).map(String::as_str).unwrap_or("");
        if found != expected.as_str() {
            return Err(Error::invalid(
                path,
                format!("`{METADATA_EPISODE}` metadata `{key}` is {found:?}, expected {expected:?} (the episode being relabelled)"),
            ));
        }
    }
    Ok(())
}
