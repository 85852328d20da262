//! Video files through the `ffmpeg` and `ffprobe` programs (Debian's `ffmpeg` package), both
//! ways. Reading: the group's episodes keep their stereo frames in MP4 files (MPEG-4 Part 2,
//! `mp4v`), a codec no maintained Rust crate decodes, and ffmpeg decodes every codec a lab's
//! recordings may use. Writing: LeRobot's video features are AV1 (SVT-AV1) in MP4, the encoder
//! LeRobot itself drives through PyAV; ffmpeg runs the same library with the same settings.
//! Frames travel as packed RGB, one at a time, so a long video never sits in memory whole.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::thread::JoinHandle;

use crate::error::{Error, Result};

/// What a video file holds (its first video stream), as ffprobe reads the container.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VideoInfo {
    /// ffmpeg's codec name (`mpeg4` for MPEG-4 Part 2, `h264`, `av1`, ...).
    pub codec: String,
    /// The codec tag in the container (`mp4v`, `avc1`, `av01`), when it has one.
    pub codec_tag: Option<String>,
    pub width: u32,
    pub height: u32,
    /// Frames in the stream: the container's count, or counted by decoding when it has none.
    pub frames: u64,
    /// The stream's nominal frame rate (`r_frame_rate`).
    pub fps: Option<f64>,
    pub pix_fmt: Option<String>,
}

fn missing_tool(tool: &str, path: &Path, e: std::io::Error) -> Error {
    let how = if e.kind() == std::io::ErrorKind::NotFound {
        format!(
            "{tool} is not installed: videos are decoded with ffmpeg (Debian/Ubuntu: apt install \
             ffmpeg; macOS: brew install ffmpeg)"
        )
    } else {
        format!("could not start {tool}: {e}")
    };
    Error::invalid(path, how)
}

/// The last non-empty line of a tool's stderr, for an error message.
fn last_line(stderr: &[u8]) -> String {
    String::from_utf8_lossy(stderr)
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("(no message)")
        .trim()
        .to_string()
}

/// Reads the first video stream's codec, size, frame count and rate with `ffprobe`.
pub fn probe(path: &Path) -> Result<VideoInfo> {
    if !path.is_file() {
        return Err(Error::invalid(path, "missing file: expected a video here"));
    }
    let run = |count: bool| -> Result<serde_json::Value> {
        let mut cmd = Command::new("ffprobe");
        cmd.args(["-v", "error", "-select_streams", "v:0"]);
        if count {
            cmd.arg("-count_frames");
        }
        cmd.args([
            "-show_entries",
            "stream=codec_name,codec_tag_string,width,height,nb_frames,nb_read_frames,r_frame_rate,pix_fmt",
            "-of",
            "json",
        ])
        .arg(path)
        .stdin(Stdio::null());
        let out = cmd.output().map_err(|e| missing_tool("ffprobe", path, e))?;
        if !out.status.success() {
            return Err(Error::invalid(
                path,
                format!("not a readable video: {}", last_line(&out.stderr)),
            ));
        }
        serde_json::from_slice(&out.stdout)
            .map_err(|e| Error::invalid(path, format!("ffprobe gave no JSON: {e}")))
    };
    let json = run(false)?;
    let Some(stream) = json["streams"].get(0) else {
        return Err(Error::invalid(path, "the file has no video stream"));
    };
    let text = |k: &str| stream[k].as_str().map(str::to_string);
    let number = |v: &serde_json::Value| v.as_str().and_then(|s| s.parse::<u64>().ok());
    let (width, height) = match (stream["width"].as_u64(), stream["height"].as_u64()) {
        (Some(w), Some(h)) if w > 0 && h > 0 => (w as u32, h as u32),
        _ => return Err(Error::invalid(path, "the video stream has no frame size")),
    };
    let frames = match number(&stream["nb_frames"]) {
        Some(n) => n,
        // Containers without an index (raw streams, some MKV): count by decoding.
        None => number(&run(true)?["streams"][0]["nb_read_frames"]).unwrap_or(0),
    };
    let fps = text("r_frame_rate").and_then(|r| {
        let (n, d) = r.split_once('/')?;
        let (n, d) = (n.parse::<f64>().ok()?, d.parse::<f64>().ok()?);
        (d > 0.0 && n > 0.0).then_some(n / d)
    });
    Ok(VideoInfo {
        codec: text("codec_name").unwrap_or_default(),
        codec_tag: text("codec_tag_string").filter(|t| !t.is_empty() && !t.starts_with('[')),
        width,
        height,
        frames,
        fps,
        pix_fmt: text("pix_fmt"),
    })
}

/// ffmpeg reading the first video stream of `path` frame for frame: no frame dropped or
/// repeated to fit a frame rate (`-fps_mode passthrough`). The caller adds the output.
fn decoder(path: &Path) -> Command {
    let mut c = Command::new("ffmpeg");
    c.args(["-v", "error", "-nostdin", "-i"]).arg(path).args([
        "-map",
        "0:v:0",
        "-fps_mode",
        "passthrough",
    ]);
    c
}

/// Decodes every frame of the first video stream, in stream order, as packed RGB
/// (`width * height * 3` bytes), calling `each(index, rgb)`; returns the number of frames.
/// No frame is dropped or repeated to fit a frame rate (`-fps_mode passthrough`).
pub fn decode_rgb(
    path: &Path,
    info: &VideoInfo,
    mut each: impl FnMut(u64, &[u8]) -> Result<()>,
) -> Result<u64> {
    let mut child = decoder(path)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| missing_tool("ffmpeg", path, e))?;
    let frame_bytes = info.width as usize * info.height as usize * 3;
    let mut buf = vec![0u8; frame_bytes];
    let mut n = 0u64;
    let mut stdout = child.stdout.take().expect("piped above");
    // stderr is read on its own thread so a chatty ffmpeg cannot fill the pipe and stall.
    let mut stderr = child.stderr.take().expect("piped above");
    let errors = std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = stderr.read_to_end(&mut v);
        v
    });
    let result = (|| -> Result<()> {
        loop {
            let mut filled = 0;
            while filled < frame_bytes {
                match stdout.read(&mut buf[filled..]) {
                    Ok(0) => break,
                    Ok(k) => filled += k,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(Error::invalid(path, format!("reading ffmpeg: {e}"))),
                }
            }
            if filled == 0 {
                return Ok(());
            }
            if filled < frame_bytes {
                return Err(Error::invalid(
                    path,
                    format!(
                        "frame {}: the decoder gave {filled} of {frame_bytes} bytes \
                         ({} x {} RGB): the video is truncated",
                        n + 1,
                        info.width,
                        info.height
                    ),
                ));
            }
            each(n, &buf)?;
            n += 1;
        }
    })();
    drop(stdout);
    let status = child.wait();
    let stderr = errors.join().unwrap_or_default();
    result?;
    match status {
        Ok(s) if s.success() => Ok(n),
        Ok(_) => Err(Error::invalid(
            path,
            format!("decoding stopped after {n} frames: {}", last_line(&stderr)),
        )),
        Err(e) => Err(Error::invalid(path, format!("waiting for ffmpeg: {e}"))),
    }
}

/// Decodes every frame of the first video stream into `dir` (empty: the files there are
/// counted) as JPEG files `<first_index + k>.jpg` (ffmpeg's MJPEG encoder at `-q:v 2`,
/// bit-exact flags so the same input gives the same bytes), in stream order, none dropped or
/// repeated; returns how many it wrote. For long, large videos (a scene camera's 1600 x 1200 at 30 Hz): ffmpeg encodes
/// several times faster than an RGB round trip through Rust's JPEG encoder.
pub fn decode_to_jpeg_files(path: &Path, dir: &Path, first_index: u64) -> Result<u64> {
    let pattern = dir.join("%d.jpg");
    let out = decoder(path)
        .args([
            "-c:v",
            "mjpeg",
            "-q:v",
            "2",
            "-pix_fmt",
            "yuvj420p",
            "-fflags",
            "+bitexact",
            "-flags",
            "+bitexact",
            "-start_number",
        ])
        .arg(first_index.to_string())
        .arg(&pattern)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .map_err(|e| missing_tool("ffmpeg", path, e))?;
    let mut n = 0u64;
    while dir.join(format!("{}.jpg", first_index + n)).is_file() {
        n += 1;
    }
    if !out.status.success() {
        return Err(Error::invalid(
            path,
            format!(
                "decoding stopped after {n} frames: {}",
                last_line(&out.stderr)
            ),
        ));
    }
    Ok(n)
}

/// Whether `ffmpeg` and `ffprobe` can be run (for tests and `inspect` hints).
pub fn available() -> bool {
    ["ffmpeg", "ffprobe"].iter().all(|t| {
        Command::new(t)
            .arg("-version")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    })
}

/// A video codec LeRobot's loaders decode (torchcodec and PyAV), as ffmpeg's encoder runs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum VideoCodec {
    /// AV1 by SVT-AV1 (`libsvtav1`): LeRobot's default since its v2 datasets.
    Av1,
    /// H.264 by x264 (`libx264`): larger files, decoded everywhere (browsers, old players).
    H264,
    /// H.265 by x265 (`libx265`).
    Hevc,
}

impl VideoCodec {
    /// The ffmpeg encoder.
    pub fn encoder(self) -> &'static str {
        match self {
            VideoCodec::Av1 => "libsvtav1",
            VideoCodec::H264 => "libx264",
            VideoCodec::Hevc => "libx265",
        }
    }

    /// The codec's name as ffprobe and PyAV report it (`info.json` `video.codec`).
    pub fn name(self) -> &'static str {
        match self {
            VideoCodec::Av1 => "av1",
            VideoCodec::H264 => "h264",
            VideoCodec::Hevc => "hevc",
        }
    }
}

impl std::str::FromStr for VideoCodec {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "av1" | "libsvtav1" => Ok(VideoCodec::Av1),
            "h264" | "libx264" => Ok(VideoCodec::H264),
            "hevc" | "h265" | "libx265" => Ok(VideoCodec::Hevc),
            other => Err(format!(
                "unknown video codec `{other}`: expected av1 (LeRobot's default), h264 or hevc"
            )),
        }
    }
}

/// How frames are encoded: LeRobot's defaults are AV1, `yuv420p`, a keyframe every 2 frames
/// (cheap random access for training loaders), CRF 30 and SVT-AV1 preset 12.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EncodeSettings {
    pub codec: VideoCodec,
    /// Constant rate factor: lower is better quality and larger files.
    pub crf: u32,
    /// Keyframe interval (GOP size) in frames.
    pub gop: u32,
    /// The encoder's speed preset (SVT-AV1 0..13; x264/x265 names such as `medium`).
    pub preset: Option<String>,
    /// Pixel format of the stream; `yuv420p` is what every decoder takes.
    pub pix_fmt: String,
}

impl Default for EncodeSettings {
    fn default() -> Self {
        EncodeSettings::for_codec(VideoCodec::Av1)
    }
}

impl EncodeSettings {
    /// LeRobot's settings for `codec` (its `VideoEncoderConfig` defaults).
    pub fn for_codec(codec: VideoCodec) -> EncodeSettings {
        EncodeSettings {
            codec,
            crf: 30,
            gop: 2,
            preset: (codec == VideoCodec::Av1).then(|| "12".to_string()),
            pix_fmt: "yuv420p".into(),
        }
    }

    fn args(&self) -> Vec<String> {
        let mut a: Vec<String> = vec!["-c:v".into(), self.codec.encoder().into()];
        if let Some(p) = &self.preset {
            a.extend(["-preset".into(), p.clone()]);
        }
        a.extend([
            "-crf".into(),
            self.crf.to_string(),
            "-g".into(),
            self.gop.to_string(),
        ]);
        match self.codec {
            VideoCodec::Av1 => a.extend(["-svtav1-params".into(), "fast-decode=0".into()]),
            VideoCodec::H264 | VideoCodec::Hevc => {}
        }
        // Codec settings in the stream (x264's SEI, x265's info) would name the encoder build.
        if self.codec == VideoCodec::Hevc {
            a.extend(["-x265-params".into(), "log-level=error:info=0".into()]);
        }
        a.extend(["-pix_fmt".into(), self.pix_fmt.clone()]);
        a
    }
}

/// An MP4 being written by an ffmpeg child from RGB frames pushed one at a time. The file
/// appears at its path only when [`VideoEncoder::finish`] succeeds (written beside it under a
/// temporary name, then renamed), so a killed export never leaves a half video behind.
pub struct VideoEncoder {
    child: Child,
    stdin: Option<ChildStdin>,
    errors: Option<JoinHandle<Vec<u8>>>,
    path: PathBuf,
    tmp: PathBuf,
    frame_bytes: usize,
    frames: u64,
}

impl VideoEncoder {
    /// Starts an encoder of `width` x `height` RGB frames at `fps` into `path`.
    pub fn start(
        path: &Path,
        width: u32,
        height: u32,
        fps: u32,
        settings: &EncodeSettings,
    ) -> Result<VideoEncoder> {
        let dir = path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir)
            .map_err(|e| Error::invalid(dir, format!("creating the folder: {e}")))?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = dir.join(format!(".{name}.tmp"));
        let mut child = Command::new("ffmpeg")
            .args(["-v", "error", "-nostdin", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-s"])
            .arg(format!("{width}x{height}"))
            .arg("-framerate")
            .arg(fps.to_string())
            .args(["-i", "pipe:0"])
            .args(settings.args())
            // No creation time, encoder version or other run-dependent metadata: the same
            // frames give the same bytes.
            .args(["-map_metadata", "-1", "-fflags", "+bitexact"])
            .args(["-flags:v", "+bitexact", "-f", "mp4"])
            .arg(&tmp)
            // SVT-AV1 prints its configuration to stderr unless told otherwise.
            .env("SVT_LOG", "1")
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| missing_tool("ffmpeg", path, e))?;
        let stdin = child.stdin.take();
        let mut stderr = child.stderr.take().expect("piped above");
        let errors = std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = stderr.read_to_end(&mut v);
            v
        });
        Ok(VideoEncoder {
            child,
            stdin,
            errors: Some(errors),
            path: path.to_path_buf(),
            tmp,
            frame_bytes: width as usize * height as usize * 3,
            frames: 0,
        })
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Bytes of the file so far (what ffmpeg has flushed: a lower bound of the final size).
    pub fn bytes_so_far(&self) -> u64 {
        std::fs::metadata(&self.tmp).map(|m| m.len()).unwrap_or(0)
    }

    /// Appends one frame: `width * height * 3` bytes of packed RGB, row-major.
    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        if rgb.len() != self.frame_bytes {
            return Err(Error::invalid(
                &self.path,
                format!(
                    "frame {}: {} bytes of RGB, expected {}",
                    self.frames,
                    rgb.len(),
                    self.frame_bytes
                ),
            ));
        }
        let stdin = self.stdin.as_mut().expect("open until finish");
        if let Err(e) = stdin.write_all(rgb) {
            // The encoder died: its own message says why.
            self.stdin = None;
            let _ = self.child.wait();
            let stderr = self
                .errors
                .take()
                .and_then(|h| h.join().ok())
                .unwrap_or_default();
            let _ = std::fs::remove_file(&self.tmp);
            return Err(Error::invalid(
                &self.path,
                format!(
                    "the video encoder stopped at frame {} ({e}): {}",
                    self.frames,
                    last_line(&stderr)
                ),
            ));
        }
        self.frames += 1;
        Ok(())
    }

    /// Closes the stream, waits for ffmpeg and moves the file into place; returns its size.
    pub fn finish(mut self) -> Result<u64> {
        drop(self.stdin.take());
        let status = self.child.wait();
        let stderr = self
            .errors
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        match status {
            Ok(s) if s.success() => {}
            Ok(_) => {
                let _ = std::fs::remove_file(&self.tmp);
                return Err(Error::invalid(
                    &self.path,
                    format!("the video encoder failed: {}", last_line(&stderr)),
                ));
            }
            Err(e) => {
                return Err(Error::invalid(
                    &self.path,
                    format!("waiting for ffmpeg: {e}"),
                ))
            }
        }
        std::fs::rename(&self.tmp, &self.path)
            .map_err(|e| Error::invalid(&self.path, format!("moving the video into place: {e}")))?;
        Ok(std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0))
    }
}

impl Drop for VideoEncoder {
    fn drop(&mut self) {
        // Not finished (an error elsewhere): stop the child and leave no temporary file.
        if self.stdin.take().is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Squared-error sums between decoded frames and their sources, per RGB channel, for the PSNR
/// an export states.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct PixelError {
    /// Sum of squared differences per channel (R, G, B), in 8-bit units.
    pub sse: [f64; 3],
    /// Values compared per channel.
    pub samples: u64,
    /// Frames compared.
    pub frames: u64,
    /// The worst frame's PSNR over its three channels (dB).
    pub min_frame_psnr_db: Option<f64>,
}

impl PixelError {
    /// Adds one frame: `decoded` and `source` are packed RGB of the same size.
    pub fn add_frame(&mut self, decoded: &[u8], source: &[u8]) {
        let mut sse = [0f64; 3];
        for (i, (&a, &b)) in decoded.iter().zip(source).enumerate() {
            let d = f64::from(a) - f64::from(b);
            sse[i % 3] += d * d;
        }
        let per_channel = (decoded.len().min(source.len()) / 3) as u64;
        for (total, add) in self.sse.iter_mut().zip(sse) {
            *total += add;
        }
        self.samples += per_channel;
        self.frames += 1;
        let frame = psnr(sse.iter().sum::<f64>() / (3 * per_channel.max(1)) as f64);
        self.min_frame_psnr_db = Some(match self.min_frame_psnr_db {
            Some(m) => m.min(frame),
            None => frame,
        });
    }

    /// Merges another file's sums.
    pub fn absorb(&mut self, other: &PixelError) {
        for (total, add) in self.sse.iter_mut().zip(other.sse) {
            *total += add;
        }
        self.samples += other.samples;
        self.frames += other.frames;
        self.min_frame_psnr_db = match (self.min_frame_psnr_db, other.min_frame_psnr_db) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
    }

    /// PSNR over every compared value (dB; infinite when identical).
    pub fn psnr_db(&self) -> f64 {
        psnr(self.sse.iter().sum::<f64>() / (3 * self.samples.max(1)) as f64)
    }

    /// PSNR per channel (R, G, B).
    pub fn channel_psnr_db(&self) -> [f64; 3] {
        self.sse.map(|s| psnr(s / self.samples.max(1) as f64))
    }
}

/// 10 log10(255² / MSE).
fn psnr(mse: f64) -> f64 {
    if mse <= 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_encoder_names_its_file_on_a_bad_frame_round_trips_frames_and_leaves_no_temp_file() {
        if !available() {
            eprintln!("SKIPPED: ffmpeg/ffprobe not installed");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.mp4");
        let settings = EncodeSettings::for_codec(VideoCodec::H264);
        let mut enc = VideoEncoder::start(&path, 16, 16, 5, &settings).unwrap();
        let err = enc.push(&[0u8; 10]).unwrap_err().to_string();
        assert!(
            err.contains("v.mp4") && err.contains("expected 768"),
            "{err}"
        );
        let frame = |i: u64| vec![(i * 60) as u8; 768];
        for i in 0..4 {
            enc.push(&frame(i)).unwrap();
        }
        enc.finish().unwrap();
        let info = probe(&path).unwrap();
        assert_eq!((info.frames, info.width, info.height), (4, 16, 16));
        let mut error = PixelError::default();
        decode_rgb(&path, &info, |n, rgb| {
            error.add_frame(rgb, &frame(n));
            Ok(())
        })
        .unwrap();
        assert_eq!(error.frames, 4);
        assert!(error.psnr_db() > 30.0, "{}", error.psnr_db());
        // An encoder dropped before `finish` (an error elsewhere) leaves nothing behind.
        let unfinished = VideoEncoder::start(&dir.path().join("w.mp4"), 16, 16, 5, &settings);
        drop(unfinished);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["v.mp4"]);
    }
}
