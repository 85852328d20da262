//! Video files as frames, through the `ffmpeg` and `ffprobe` programs (Debian's `ffmpeg`
//! package): the group's episodes keep their stereo frames in MP4 files (MPEG-4 Part 2,
//! `mp4v`), a codec no maintained Rust crate decodes, and ffmpeg decodes every codec a lab's
//! recordings may use. Frames come out as packed RGB, one at a time, so a long video never sits
//! in memory whole.

use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};

use gazeline_base::error::{Error, Result};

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

/// Decodes every frame of the first video stream, in stream order, as packed RGB
/// (`width * height * 3` bytes), calling `each(index, rgb)`; returns the number of frames.
/// No frame is dropped or repeated to fit a frame rate (`-fps_mode passthrough`).
pub fn decode_rgb(
    path: &Path,
    info: &VideoInfo,
    mut each: impl FnMut(u64, &[u8]) -> Result<()>,
) -> Result<u64> {
    let mut child = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(path)
        .args([
            "-map",
            "0:v:0",
            "-fps_mode",
            "passthrough",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ])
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
