//! The `gazeline` command line: parses arguments, calls the library, prints one summary.
//! Each command is a module of `commands/` (its arguments and its `run`).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// stdout writes that end the program quietly when the reader has gone (`gazeline inspect X |
/// head`): `print!` would panic on the closed pipe. Defined before `mod commands` so the
/// commands can use them.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        write!(std::io::stdout().lock(), $($arg)*)?
    }};
}
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)?
    }};
}

mod commands;

#[derive(Parser)]
#[command(
    name = "gazeline",
    version,
    about = "Gaze-teleoperation recordings to MCAP/Parquet datasets",
    long_about = "gazeline turns gaze-based teleoperation sessions (stereo frames, eye-tracker gaze, \
                  UR5 states, each on its own clock) into fixed-rate episodes that Foxglove, Rerun, \
                  pandas, DuckDB and LeRobot open.\n\nStart with `gazeline inspect sample_logs/<session>`."
)]
struct Cli {
    /// More log output (-v debug, -vv trace); GAZELINE_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Only errors; no progress bars.
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

/// The commands in the order `--help` lists them; each one's help text is on its `Args`.
#[derive(Subcommand)]
enum Command {
    Synth(commands::synth::Args),
    Inspect(commands::inspect::Args),
    Clocks(commands::clocks::Args),
    Ingest(commands::ingest::Args),
    Split(commands::split::Args),
    Segment(commands::segment::Args),
    Export(commands::export::Args),
    Merge(commands::merge::Args),
    Train(commands::train::Args),
    Analyze(commands::analyze::Args),
    Demo(commands::demo::Args),
    Evaluate(commands::evaluate::Args),
    #[command(name = "__probe-hdf5", hide = true)]
    ProbeHdf5(commands::probe_hdf5::Args),
    Verify(commands::verify::Args),
    Sim(commands::sim::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.verbose, cli.quiet);
    match run(cli) {
        Ok(code) => code,
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

/// The reader of stdout closed it (`| head`): not an error of ours.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn init_logging(verbose: u8, quiet: bool) {
    let default = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "info",
        (false, 1) => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("GAZELINE_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .init();
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let progress = !cli.quiet;
    match cli.command {
        Command::Synth(args) => commands::synth::run(args),
        Command::Inspect(args) => commands::inspect::run(args),
        Command::Clocks(args) => commands::clocks::run(args),
        Command::Ingest(args) => commands::ingest::run(args, progress),
        Command::Split(args) => commands::split::run(args),
        Command::Segment(args) => commands::segment::run(args, progress),
        Command::Export(args) => commands::export::run(args, progress),
        Command::Merge(args) => commands::merge::run(args, progress),
        Command::Train(args) => commands::train::run(args, progress),
        Command::Analyze(args) => commands::analyze::run(args, progress),
        Command::Demo(args) => commands::demo::run(args, progress),
        Command::Evaluate(args) => commands::evaluate::run(args),
        Command::ProbeHdf5(args) => commands::probe_hdf5::run(args),
        Command::Verify(args) => commands::verify::run(args),
        Command::Sim(args) => commands::sim::run(args, progress),
    }
}
