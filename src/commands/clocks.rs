//! `gazeline clocks`.

use std::path::PathBuf;
use std::process::ExitCode;

use gazeline_pipeline::session_clocks::{self, SyncLineOptions};

/// Find the gaze clock's mapping (`gaze.clock` in session.toml) from a TTL sync line that the
/// robot and the eye tracker both logged: the edges of robot digital output BIT in the RTDE
/// CSV (on the robot clock of session.toml) against the Glasses 3 sync-port events. Prints
/// each matched edge with its residual; writes the mapping only with --write.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline clocks sessions/replace_s1_0000\n  gazeline clocks SESSION --robot-column actual_digital_output_bits --bit 3 --write\n\nThe line should be pulsed at irregular intervals (e.g. 0.3-2 s apart) for the whole recording:\nthe pattern of intervals tells which edge is which, so a missed edge does not break the match.\nExit codes: 0 a mapping was found (and written with --write), 1 none could be found."
)]
pub struct Args {
    /// A session folder (or its session.toml).
    session: PathBuf,
    /// The glasses' event file holding the sync-port events (default: eventdata.gz beside the
    /// gaze file).
    #[arg(long)]
    events: Option<PathBuf>,
    /// The robot CSV column that logs the line: a bit mask (actual_digital_output_bits,
    /// actual_digital_input_bits) or a Boolean register column.
    #[arg(long, default_value = "actual_digital_output_bits")]
    robot_column: String,
    /// The bit of --robot-column (0-7 standard, 8-15 configurable, 16-17 tool).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..64))]
    bit: u32,
    /// The sync-port direction the glasses logged the line in: "in" when the robot drives it.
    #[arg(long, default_value = "in")]
    direction: String,
    /// How far (s) a matched edge may sit from its partner (default 1.5 robot rows).
    #[arg(long)]
    tolerance_s: Option<f64>,
    /// Write the found mapping into session.toml's [gaze.clock] (the rest of the file is kept
    /// as it is, comments included).
    #[arg(long)]
    write: bool,
    /// Without a sync line: a coarse check of gaze.clock from how the gaze follows the hand
    /// (the TCP seen through camera.base_from_left_camera); finds offsets of seconds, not
    /// milliseconds, and never writes.
    #[arg(long, conflicts_with = "write")]
    hand: bool,
    /// For streams read from a ROS 2 bag: each sender's clock against the recorder's, from
    /// every message's `header.stamp` and `log_time` (the line under all of them), and each
    /// stream's clock through the robot's (or the first bag stream's); --write puts them in.
    #[arg(long, conflicts_with = "hand")]
    receive: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let dir = session_clocks::session_dir(&args.session);
    let (text, warnings, refused) = if args.hand {
        let r = session_clocks::hand_check(&dir)?;
        (r.to_string(), r.warnings, None)
    } else if args.receive {
        let r = session_clocks::receive_clocks(&dir, args.write)?;
        (r.to_string(), r.warnings, r.write_refused)
    } else {
        let opts = SyncLineOptions {
            events: args.events,
            robot_column: args.robot_column,
            bit: args.bit,
            direction: args.direction,
            tolerance_s: args.tolerance_s,
            write: args.write,
        };
        let r = session_clocks::sync_line(&dir, &opts)?;
        (r.to_string(), r.warnings, r.write_refused)
    };
    out!("{text}");
    for w in warnings {
        eprintln!("warning: {w}");
    }
    match refused {
        Some(why) => anyhow::bail!(why),
        None => Ok(ExitCode::SUCCESS),
    }
}
