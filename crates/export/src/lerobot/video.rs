//! LeRobot `video` features: each camera's frames encoded into MP4 files as LeRobot lays them
//! out (v2.1: one file per episode; v3.0: episodes appended to a camera's file until it passes
//! `video_files_size_in_mb`), and every file decoded again afterwards and compared with the
//! stored frames, so the export states the pixel error it made (PSNR per feature).
//!
//! A v3.0 file is encoded in one pass over all its episodes rather than concatenated from
//! per-episode files: concatenated MP4s drift by a few ticks of the container's time base at
//! each join (0.3 ms measured with ffmpeg's concat), past the 0.1 ms LeRobot allows between a
//! queried and a decoded timestamp. In one pass frame `n` of a file sits at exactly `n / fps`.

use std::path::Path;

use gazeline_base::error::{Error, Result};
use gazeline_base::video::{self, EncodeSettings, PixelError, VideoEncoder, VideoInfo};
use gazeline_session::episode::Frame;

use super::layout::{CHUNKS_SIZE, VIDEOS_DIR};
use crate::images::decode_rgb8;
use crate::PlannedEpisode;
use gazeline_formats::dataset::DatasetManifest;
use gazeline_formats::frame_table::{self, Images};

/// Where a camera's files go.
#[derive(Debug, Clone, Copy)]
pub(crate) enum VideoLayout {
    /// `videos/chunk-CCC/<key>/episode_EEEEEE.mp4`, one per episode.
    V21,
    /// `videos/<key>/chunk-CCC/file-FFF.mp4`, whole episodes, a new file once one holds at
    /// least `limit_bytes`.
    V3 { limit_bytes: u64 },
}

/// Where an episode's frames are in a camera's video files.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct VideoLocation {
    pub chunk: i64,
    pub file: i64,
    /// Time of the episode's first frame in the file (s).
    pub from_s: f64,
    /// `from_s` plus the episode's duration (frames / fps).
    pub to_s: f64,
}

/// One finished video file.
#[derive(Debug, Clone)]
pub(crate) struct VideoFile {
    pub rel_path: String,
    pub bytes: u64,
}

struct OpenFile {
    encoder: VideoEncoder,
    rel_path: String,
    chunk: i64,
    file: i64,
    /// Plan positions of the episodes it holds, in order.
    episodes: Vec<usize>,
}

/// One camera feature's videos, written as the episodes come.
pub(crate) struct CameraVideo {
    pub key: String,
    /// 0 left, 1 right.
    eye: usize,
    layout: VideoLayout,
    settings: EncodeSettings,
    open: Option<OpenFile>,
    files_started: usize,
    pub files: Vec<VideoFile>,
    /// Per plan position.
    pub locations: Vec<Option<VideoLocation>>,
    pub error: PixelError,
}

impl CameraVideo {
    pub fn new(
        key: &str,
        eye: usize,
        layout: VideoLayout,
        settings: &EncodeSettings,
        episodes: usize,
    ) -> CameraVideo {
        CameraVideo {
            key: key.to_string(),
            eye,
            layout,
            settings: settings.clone(),
            open: None,
            files_started: 0,
            files: Vec::new(),
            locations: vec![None; episodes],
            error: PixelError::default(),
        }
    }

    fn frame_bytes<'a>(&self, f: &'a Frame) -> &'a [u8] {
        if self.eye == 0 {
            &f.image_left
        } else {
            &f.image_right
        }
    }

    /// Encodes one episode's frames (decoded from the stored JPEG/PNG bytes).
    #[allow(clippy::too_many_arguments)]
    pub fn add_episode(
        &mut self,
        out: &Path,
        dataset_dir: &Path,
        manifest: &DatasetManifest,
        plan: &[PlannedEpisode],
        position: usize,
        frames: &[Frame],
        source: &Path,
    ) -> Result<()> {
        let p = &plan[position];
        let full = match (&self.open, self.layout) {
            (Some(_), VideoLayout::V21) => true,
            (Some(o), VideoLayout::V3 { limit_bytes }) => o.encoder.bytes_so_far() >= limit_bytes,
            (None, _) => false,
        };
        if full {
            self.close(out, dataset_dir, manifest, plan)?;
        }
        if self.open.is_none() {
            let n = self.files_started;
            let (rel_path, chunk, file) = match self.layout {
                VideoLayout::V21 => (
                    format!(
                        "{}/chunk-{:03}/{}/episode_{:06}.mp4",
                        VIDEOS_DIR,
                        p.index / CHUNKS_SIZE,
                        self.key,
                        p.index
                    ),
                    (p.index / CHUNKS_SIZE) as i64,
                    p.index as i64,
                ),
                VideoLayout::V3 { .. } => {
                    let (c, f) = (n / CHUNKS_SIZE, n % CHUNKS_SIZE);
                    (
                        format!("{}/{}/chunk-{c:03}/file-{f:03}.mp4", VIDEOS_DIR, self.key),
                        c as i64,
                        f as i64,
                    )
                }
            };
            let encoder = VideoEncoder::start(
                &out.join(&rel_path),
                manifest.width_px,
                manifest.height_px,
                manifest.fps,
                &self.settings,
            )?;
            self.files_started += 1;
            self.open = Some(OpenFile {
                encoder,
                rel_path,
                chunk,
                file,
                episodes: Vec::new(),
            });
        }
        let fps = f64::from(manifest.fps);
        let eye = self.eye;
        let key = self.key.clone();
        let o = self.open.as_mut().expect("opened above");
        let first = o.encoder.frames();
        for f in frames {
            let bytes = if eye == 0 {
                &f.image_left
            } else {
                &f.image_right
            };
            let rgb = decode_rgb8(bytes, manifest.width_px, manifest.height_px)
                .map_err(|e| Error::invalid(source, format!("{key} row {}: {e}", f.frame_index)))?;
            o.encoder.push(rgb.as_raw())?;
        }
        o.episodes.push(position);
        self.locations[position] = Some(VideoLocation {
            chunk: o.chunk,
            file: o.file,
            from_s: first as f64 / fps,
            to_s: (first + frames.len() as u64) as f64 / fps,
        });
        Ok(())
    }

    /// Finishes the open file, if any (call once after the last episode).
    pub fn finish(
        &mut self,
        out: &Path,
        dataset_dir: &Path,
        manifest: &DatasetManifest,
        plan: &[PlannedEpisode],
    ) -> Result<()> {
        if self.open.is_some() {
            self.close(out, dataset_dir, manifest, plan)?;
        }
        Ok(())
    }

    /// Closes the open file, then decodes it and compares every frame with the stored one.
    fn close(
        &mut self,
        out: &Path,
        dataset_dir: &Path,
        manifest: &DatasetManifest,
        plan: &[PlannedEpisode],
    ) -> Result<()> {
        let o = self.open.take().expect("called with a file open");
        let expected = o.encoder.frames();
        let bytes = o.encoder.finish()?;
        let path = out.join(&o.rel_path);
        let info = VideoInfo {
            codec: self.settings.codec.name().into(),
            codec_tag: None,
            width: manifest.width_px,
            height: manifest.height_px,
            frames: expected,
            fps: Some(f64::from(manifest.fps)),
            pix_fmt: Some(self.settings.pix_fmt.clone()),
        };
        // The stored frames again, episode by episode, in the order they were encoded.
        let mut sources = o.episodes.iter().map(|&i| {
            let src = dataset_dir.join(&plan[i].entry.parquet);
            frame_table::read_episode_with(&src, Images::Load).map(|t| (src, t.frames))
        });
        let mut current: Option<(std::path::PathBuf, Vec<Frame>)> = None;
        let mut row = 0usize;
        let mut error = PixelError::default();
        let decoded = video::decode_rgb(&path, &info, |n, rgb| {
            loop {
                if let Some((_, frames)) = &current {
                    if row < frames.len() {
                        break;
                    }
                }
                current = match sources.next() {
                    Some(r) => Some(r?),
                    None => {
                        return Err(Error::invalid(
                            &path,
                            format!("frame {n}: more frames than the {expected} encoded"),
                        ))
                    }
                };
                row = 0;
            }
            let (src, frames) = current.as_ref().expect("filled above");
            let f = &frames[row];
            let source = decode_rgb8(self.frame_bytes(f), manifest.width_px, manifest.height_px)
                .map_err(|e| Error::invalid(src, format!("{} row {row}: {e}", self.key)))?;
            error.add_frame(rgb, source.as_raw());
            row += 1;
            Ok(())
        })?;
        if decoded != expected {
            return Err(Error::invalid(
                &path,
                format!(
                    "decodes to {decoded} frames, but {expected} were encoded: \
                     the encoder dropped or duplicated frames"
                ),
            ));
        }
        self.error.absorb(&error);
        self.files.push(VideoFile {
            rel_path: o.rel_path,
            bytes,
        });
        Ok(())
    }
}
