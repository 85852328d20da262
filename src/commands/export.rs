//! `gazeline export`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use gazeline_export::{
    EncodeSettings, ExportFormat, ExportOptions, GazeNames, LerobotRelease, VideoCodec,
};

use gazeline_base::shard::{self, ShardArg};

/// Export a dataset as training shards or a LeRobot dataset (v3.0 or v2.1).
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline export /tmp/ds --format shards --out /tmp/shards\n  gazeline export /tmp/ds --format lerobot-v3 --out /tmp/ds_lerobot            # lerobot >= 0.4 (newest: 0.7)\n  gazeline export /tmp/ds --format lerobot-v3 --video --out /tmp/ds_video     # MP4 cameras (AV1), as LeRobot records\n  gazeline export /tmp/ds --format lerobot-v3 --lerobot-version 0.4 --out /tmp/ds_04\n  gazeline export /tmp/ds --format lerobot-v2.1 --out /tmp/ds_v21               # lerobot 0.3.x, openpi, GR00T\n  gazeline export /tmp/ds --format lerobot-v2.1 --video --gaze-names av-aloha --out /tmp/ds_av\n  gazeline export /data/ds --format lerobot-v3 --out /scratch/exp/$SLURM_ARRAY_TASK_ID --shard auto   # one share; then gazeline merge"
)]
pub struct Args {
    dataset: PathBuf,
    /// shards | lerobot-v3 | lerobot-v2.1
    #[arg(long)]
    format: ExportFormat,
    #[arg(long)]
    out: PathBuf,
    /// Shards: target size of one shard, in MB (whole episodes; one may exceed it).
    #[arg(long, default_value_t = 256)]
    shard_size_mb: u64,
    /// LeRobot v3: data file size in MB (`data_files_size_in_mb`).
    #[arg(long, default_value_t = 100)]
    data_file_size_mb: u64,
    /// LeRobot: cameras as MP4 video features (needs ffmpeg), not images in the data files.
    #[arg(long)]
    video: bool,
    /// With --video: av1 (SVT-AV1, LeRobot's default), h264 or hevc.
    #[arg(long, default_value = "av1", requires = "video")]
    video_codec: VideoCodec,
    /// With --video: constant rate factor (lower: better and larger). LeRobot's default 30.
    #[arg(long, requires = "video")]
    crf: Option<u32>,
    /// With --video: keyframe interval in frames. LeRobot's default 2.
    #[arg(long, requires = "video")]
    gop: Option<u32>,
    /// With --video: the encoder's preset (SVT-AV1 0-13, LeRobot's 12; x264/x265 names).
    #[arg(long, requires = "video")]
    preset: Option<String>,
    /// LeRobot v3 with --video: size in MB after which a camera's next video file starts.
    #[arg(long, default_value_t = 200)]
    video_file_size_mb: u64,
    /// LeRobot: the release to write for (0.3 for v2.1; 0.4 to 0.7 for v3). Decides where
    /// subtasks go: language columns from 0.6, `annotation.human.subtask` before. Default:
    /// the newest release that reads the format.
    #[arg(long)]
    lerobot_version: Option<LerobotRelease>,
    /// LeRobot: gaze feature names: gazeline (gaze.left_px, gaze.left_norm, gaze.valid) or
    /// av-aloha (left_eye, right_eye in [-1, 1], cameras zed_cam_left/right).
    #[arg(long, default_value = "gazeline")]
    gaze_names: GazeNames,
    /// Export only the K-th of N contiguous shares of the episodes (in export order), with
    /// `export-shard.json` for `gazeline merge`; `auto`: K and N from the array task's
    /// environment (docs/scale.md).
    #[arg(long, value_name = "K/N|auto")]
    shard: Option<ShardArg>,
    /// The shard count for `--shard auto` where the engine does not give it (Kubernetes);
    /// default: GAZELINE_SHARD_COUNT.
    #[arg(long, value_name = "N")]
    shard_count: Option<u32>,
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args {
        dataset,
        format,
        out,
        shard_size_mb,
        data_file_size_mb,
        video,
        video_codec,
        crf,
        gop,
        preset,
        video_file_size_mb,
        lerobot_version,
        gaze_names,
        shard,
        shard_count,
    } = args;
    let shard = shard::resolve(shard, shard_count)?;
    let video = video.then(|| {
        let mut s = EncodeSettings::for_codec(video_codec);
        s.crf = crf.unwrap_or(s.crf);
        s.gop = gop.unwrap_or(s.gop).max(1);
        if preset.is_some() {
            s.preset = preset;
        }
        s
    });
    if video.is_some() && !gazeline_export::video_available() {
        anyhow::bail!(
            "--video needs the ffmpeg program (Debian/Ubuntu: apt install ffmpeg; macOS: brew install ffmpeg)"
        );
    }
    let opts = ExportOptions {
        shard_target_bytes: shard_size_mb * 1024 * 1024,
        data_file_size_mb,
        progress,
        video,
        video_file_size_mb: video_file_size_mb.max(1),
        lerobot_release: lerobot_version.unwrap_or(LerobotRelease::default_for(format)),
        gaze_names,
        shard,
        ..ExportOptions::new(format)
    };
    let _lock = super::lock(&out, "export")?;
    let summary = gazeline_export::run(&dataset, &out, &opts)
        .with_context(|| format!("exporting {} as {format}", dataset.display()))?;
    out!("{}", gazeline_export::render_summary(&summary));
    Ok(ExitCode::SUCCESS)
}
