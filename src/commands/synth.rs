//! `gazeline synth`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// Write synthetic Replace-task sessions in real device formats.
#[derive(clap::Args)]
#[command(after_help = "Example:\n  gazeline synth --out /tmp/sessions --sessions 40 --seed 1")]
pub struct Args {
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 3)]
    sessions: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// SD in metres (per horizontal axis) of where the operator first arrives above each pick
    /// and place spot before correcting onto it: demonstrations with recoveries, for training
    /// policies that act in a closed loop (0 = on the spot every time)
    #[arg(long, default_value_t = 0.0, value_parser = non_negative)]
    approach_miss_m: f64,
    /// Add a TTL sync line: robot digital output 0 (RTDE actual_digital_output_bits) wired to
    /// the glasses' sync port (gaze/eventdata.gz), pulsed at irregular intervals; `gazeline
    /// clocks` finds the gaze clock from it
    #[arg(long)]
    sync_ttl: bool,
    /// Record gaze, robot and camera frame times through Lab Streaming Layer: one XDF file
    /// (lsl/recording.xdf) with three streams on their own clocks and LabRecorder's clock
    /// offsets, instead of the device files
    #[arg(long, conflicts_with = "sync_ttl")]
    lsl: bool,
}

fn non_negative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!(
            "expected a distance in metres, 0 or more; got {s:?}"
        )),
    }
}

/// Prints each session folder written; the count goes to stderr.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Args {
        out,
        sessions,
        seed,
        approach_miss_m,
        sync_ttl,
        lsl,
    } = args;
    let operator = gazeline_synth::Operator {
        approach_miss_sd_m: approach_miss_m,
    };
    let dirs = gazeline_synth::generate_rig(
        &out,
        sessions,
        seed,
        &operator,
        gazeline_synth::Rig { sync_ttl, lsl },
    )
    .with_context(|| format!("writing synthetic sessions to {}", out.display()))?;
    for d in &dirs {
        outln!("{}", d.display());
    }
    eprintln!(
        "wrote {} synthetic Replace session(s) (seed {seed}) to {}",
        dirs.len(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}
