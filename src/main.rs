//! The `gazeline` command line: parses arguments, calls the library, prints one summary.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

use gazeline_pipeline::ingest::{IngestOptions, Shard};
use gazeline_pipeline::sync::SyncOptions;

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

#[derive(Subcommand)]
enum Command {
    /// Write synthetic Replace-task sessions in real device formats.
    #[command(
        after_help = "Example:\n  gazeline synth --out /tmp/sessions --sessions 40 --seed 1"
    )]
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 3)]
        sessions: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Describe a session folder, a device file, an MCAP episode or a dataset.
    #[command(
        after_help = "Examples:\n  gazeline inspect sample_logs/replace_s7_0000\n  gazeline inspect sample_logs/replace_s7_0000/gaze/gazedata.gz --json"
    )]
    Inspect {
        path: PathBuf,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Convert sessions into a dataset of MCAP + Parquet episodes (with split and subtasks).
    #[command(
        after_help = "Examples:\n  gazeline ingest sample_logs --out /tmp/ds\n  gazeline ingest /data/sessions --out /data/ds --shard 3/8   # one share of a batch array"
    )]
    Ingest {
        /// Session folders, or folders that contain session folders.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Rate of the episode grid (frames per second).
        #[arg(long, default_value_t = 5)]
        fps: u32,
        /// Worker threads (default: all cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Take only a deterministic share K of N of the sessions.
        #[arg(long)]
        shard: Option<Shard>,
        /// Longest gaze gap filled by interpolation, in seconds.
        #[arg(long, default_value_t = 0.3)]
        gaze_fill_max: f64,
    },
    /// Assign train/val sides by episode (stable when episodes are added).
    #[command(
        after_help = "Example:\n  gazeline split /tmp/ds --val 0.1 --seed 0 --stratify green_plate"
    )]
    Split {
        dataset: PathBuf,
        #[arg(long, default_value_t = 0.1)]
        val: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Stratify by an episode key (`green_plate` for Replace).
        #[arg(long)]
        stratify: Option<String>,
    },
    /// Segment the episodes into subtasks again (gripper events, a task file, manual overrides).
    #[command(
        after_help = "Examples:\n  gazeline segment /tmp/ds\n  gazeline segment /tmp/ds --overrides fixes.toml   # [episodes.<id>] start_s.<subtask> = t or start_frame.<subtask> = i\n  gazeline segment /tmp/ds --task my_task.toml"
    )]
    Segment {
        dataset: PathBuf,
        /// A task TOML (ordered subtasks and the gripper event that ends each); default: the
        /// built-in task of each episode's task name.
        #[arg(long)]
        task: Option<PathBuf>,
        /// Manual subtask starts per episode; they win over events and existing boundaries.
        #[arg(long)]
        overrides: Option<PathBuf>,
    },
    /// Export a dataset as training shards or a LeRobot dataset (v3.0 or v2.1).
    #[command(
        after_help = "Examples:\n  gazeline export /tmp/ds --format shards --out /tmp/shards\n  gazeline export /tmp/ds --format lerobot-v3 --out /tmp/ds_lerobot   # lerobot >= 0.4\n  gazeline export /tmp/ds --format lerobot-v2.1 --out /tmp/ds_v21      # lerobot 0.3.x, openpi, GR00T"
    )]
    Export {
        dataset: PathBuf,
        /// shards | lerobot-v3 | lerobot-v2.1
        #[arg(long)]
        format: gazeline_formats::export::ExportFormat,
        #[arg(long)]
        out: PathBuf,
        /// Shards: target size of one shard, in MB (whole episodes; one may exceed it).
        #[arg(long, default_value_t = 256)]
        shard_size_mb: u64,
        /// LeRobot v3: data file size in MB (`data_files_size_in_mb`).
        #[arg(long, default_value_t = 100)]
        data_file_size_mb: u64,
    },
    /// Train a gaze or policy predictor (candle; CPU, or CUDA with `--features cuda`) on a dataset or training shards.
    #[command(
        after_help = "Examples:\n  gazeline train /tmp/ds --net gaze --arch transformer --out /tmp/models/gaze_transformer\n  gazeline train /tmp/shards --net policy --arch transformer --epochs 20 --out /tmp/models/policy\n  gazeline train /tmp/ds --arch lstm --out /tmp/models/gaze_lstm --resume   # continue after a stop"
    )]
    Train {
        /// A dataset folder (`gazeline ingest`) or training shards (`gazeline export --format shards`).
        input: PathBuf,
        #[arg(long, default_value = "gaze", value_parser = ["gaze", "policy"])]
        net: String,
        #[arg(long, default_value = "transformer", value_parser = ["transformer", "lstm", "nonseq"])]
        arch: String,
        /// Model folder to write (model.safetensors, config.json, metrics.json, checkpoint/).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 30)]
        epochs: usize,
        /// Episodes per minibatch.
        #[arg(long, default_value_t = 8)]
        batch_size: usize,
        #[arg(long, default_value_t = 1e-3)]
        lr: f64,
        #[arg(long, default_value_t = 1e-4)]
        weight_decay: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Stop after this many optimizer steps (smoke runs).
        #[arg(long)]
        max_steps: Option<usize>,
        /// Continue from OUT/checkpoint when it exists.
        #[arg(long)]
        resume: bool,
        /// Width of the embedding and temporal block (default 64).
        #[arg(long)]
        d_model: Option<usize>,
        /// Transformer encoder layers (default 2).
        #[arg(long)]
        layers: Option<usize>,
        /// Attention heads (default 4).
        #[arg(long)]
        heads: Option<usize>,
        /// Dropout (default 0.1).
        #[arg(long)]
        dropout: Option<f64>,
        /// cpu, or cuda / cuda:N in a build with `--features cuda`.
        #[arg(long, default_value = "cpu")]
        device: gazeline_nn::DeviceSpec,
    },
    /// Run gaze models over episodes: attention maps, gaze metrics, a Rerun recording, figures.
    #[command(
        after_help = "Examples:\n  gazeline analyze /tmp/ds --model sample_logs/models/gaze_transformer --baseline sample_logs/models/gaze_lstm --baseline sample_logs/models/gaze_nonseq --rrd /tmp/analysis.rrd --figures /tmp/figures --report /tmp/report.json\n  rerun /tmp/analysis.rrd\n  gazeline analyze /tmp/ds --model M --episodes replace_s7_0001 --connect rerun+http://127.0.0.1:9876/proxy"
    )]
    Analyze {
        dataset: PathBuf,
        /// The gaze model whose attention is analyzed (a Transformer for M and S).
        #[arg(long)]
        model: PathBuf,
        /// A baseline gaze model to compare (repeatable).
        #[arg(long)]
        baseline: Vec<PathBuf>,
        /// train | val | all
        #[arg(long, default_value = "val")]
        split: String,
        /// Comma-separated episode ids (instead of a split).
        #[arg(long, value_delimiter = ',')]
        episodes: Option<Vec<String>>,
        /// Write the Rerun recording here (open with `rerun OUT.rrd`).
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Stream to a running Rerun viewer instead (e.g. rerun+http://127.0.0.1:9876/proxy).
        #[arg(long)]
        connect: Option<String>,
        /// Write PNG figures into this folder.
        #[arg(long)]
        figures: Option<PathBuf>,
        /// Write every figure's numbers as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Encoder layer whose attention is analyzed (default: the last).
        #[arg(long)]
        layer: Option<usize>,
        /// cpu, or cuda / cuda:N in a build with `--features cuda`.
        #[arg(long, default_value = "cpu")]
        device: gazeline_nn::DeviceSpec,
    },
    /// The whole flow on sample_logs/ with the shipped models: ingest, split, segment, export, analyze.
    #[command(after_help = "Example:\n  cargo run --release -- demo --out out/demo")]
    Demo {
        /// Where every output goes.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// The sessions and models (sample_logs/ of the repository by default).
        #[arg(long, default_value = "sample_logs")]
        sample_logs: PathBuf,
    },
    /// Table I: successful-gaze rate and pixel distance of gaze models on a dataset split.
    #[command(
        after_help = "Example:\n  gazeline evaluate /tmp/ds --model sample_logs/models/gaze_transformer --model sample_logs/models/gaze_lstm --split val"
    )]
    Evaluate {
        dataset: PathBuf,
        /// A gaze model folder; repeat to compare models.
        #[arg(long, required = true)]
        model: Vec<PathBuf>,
        /// train | val | all
        #[arg(long, default_value = "val")]
        split: String,
        /// Print JSON instead of the table.
        #[arg(long)]
        json: bool,
        /// cpu, or cuda / cuda:N in a build with `--features cuda`.
        #[arg(long, default_value = "cpu")]
        device: gazeline_nn::DeviceSpec,
    },
    /// Internal: read an HDF5 episode the way ingest will, in a child process of ingest.
    #[command(name = "__probe-hdf5", hide = true)]
    ProbeHdf5 { file: PathBuf },
    /// Check a dataset or export folder: hashes, MCAP CRCs and indexes, Parquet schema and
    /// counts, split and subtask labels. Exit code 0 only when every check holds.
    #[command(
        after_help = "Examples:\n  gazeline verify /tmp/ds\n  gazeline verify /tmp/shards --json\n\nExit codes: 0 every check holds, 2 some check failed (each is listed), 1 not a dataset or export folder."
    )]
    Verify {
        path: PathBuf,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

/// stdout writes that end the program quietly when the reader has gone (`gazeline inspect X |
/// head`): `print!` would panic on the closed pipe.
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
        Command::Synth {
            out,
            sessions,
            seed,
        } => {
            let dirs = gazeline_synth::generate(&out, sessions, seed)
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
        Command::Inspect { path, json } => {
            let report = gazeline::inspect::inspect(&path)
                .with_context(|| format!("inspecting {}", path.display()))?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                out!("{report}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Ingest {
            inputs,
            out,
            fps,
            jobs,
            shard,
            gaze_fill_max,
        } => {
            let opts = IngestOptions {
                sync: SyncOptions {
                    fps,
                    gaze_fill_max_s: gaze_fill_max,
                    ..SyncOptions::default()
                },
                jobs,
                shard,
                progress,
                // Damaged .h5 files can crash libhdf5 itself: read each in a child first.
                hdf5_probe_exe: cfg!(feature = "hdf5")
                    .then(std::env::current_exe)
                    .and_then(|r| r.ok()),
                ..IngestOptions::default()
            };
            let _lock = lock(&out, "ingest")?;
            let summary = gazeline_pipeline::ingest::run(&inputs, &out, &opts)
                .with_context(|| format!("ingesting into {}", out.display()))?;
            out!("{}", gazeline_pipeline::ingest::render_summary(&summary));
            Ok(if summary.failures.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(2)
            })
        }
        Command::Split {
            dataset,
            val,
            seed,
            stratify,
        } => {
            let _lock = lock(&dataset, "split")?;
            let sides = gazeline_pipeline::split::run(&dataset, val, seed, stratify.as_deref())
                .with_context(|| format!("splitting {}", dataset.display()))?;
            let n_val = sides
                .values()
                .filter(|s| **s == gazeline_pipeline::split::Side::Val)
                .count();
            outln!(
                "split {}: {} train, {} val (seed {seed}{})",
                dataset.display(),
                sides.len() - n_val,
                n_val,
                stratify
                    .map(|s| format!(", stratified by {s}"))
                    .unwrap_or_default()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Segment {
            dataset,
            task,
            overrides,
        } => {
            let _lock = lock(&dataset, "segment")?;
            let summary = gazeline_pipeline::segment::run_with_progress(
                &dataset,
                task.as_deref(),
                overrides.as_deref(),
                progress,
            )
            .with_context(|| format!("segmenting {}", dataset.display()))?;
            out!("{}", gazeline_pipeline::segment::render_summary(&summary));
            Ok(if summary.failures.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(2)
            })
        }
        Command::Export {
            dataset,
            format,
            out,
            shard_size_mb,
            data_file_size_mb,
        } => {
            let opts = gazeline_formats::export::ExportOptions {
                shard_target_bytes: shard_size_mb * 1024 * 1024,
                data_file_size_mb,
                progress,
                ..gazeline_formats::export::ExportOptions::new(format)
            };
            let _lock = lock(&out, "export")?;
            let summary = gazeline_formats::export::run(&dataset, &out, &opts)
                .with_context(|| format!("exporting {} as {format}", dataset.display()))?;
            out!("{}", gazeline_formats::export::render_summary(&summary));
            Ok(ExitCode::SUCCESS)
        }
        Command::Train {
            input,
            net,
            arch,
            out,
            epochs,
            batch_size,
            lr,
            weight_decay,
            seed,
            max_steps,
            resume,
            d_model,
            layers,
            heads,
            dropout,
            device,
        } => {
            let _lock = lock(&out, "train")?;
            let mut opts = gazeline_learn::train::TrainOptions::new(net.parse().map_err(anyhow::Error::msg)?, arch.parse().map_err(anyhow::Error::msg)?);
            let m = &mut opts.model;
            m.d_model = d_model.unwrap_or(m.d_model);
            m.n_layers = layers.unwrap_or(m.n_layers);
            m.n_heads = heads.unwrap_or(m.n_heads);
            m.dropout = dropout.unwrap_or(m.dropout);
            opts.epochs = epochs;
            opts.batch_size = batch_size;
            opts.learning_rate = lr;
            opts.weight_decay = weight_decay;
            opts.seed = seed;
            opts.max_steps = max_steps;
            opts.resume = resume;
            opts.show_progress = progress;
            opts.device = device;
            opts.command = command_line();
            let summary = gazeline_learn::train::train(&input, &out, &opts)
                .with_context(|| format!("training on {}", input.display()))?;
            out!("{}", gazeline_learn::train::render_summary(&summary));
            Ok(ExitCode::SUCCESS)
        }
        Command::Analyze {
            dataset,
            model,
            baseline,
            split,
            episodes,
            rrd,
            connect,
            figures,
            report,
            layer,
            device,
        } => {
            if rrd.is_none() && connect.is_none() && figures.is_none() && report.is_none() {
                tracing::info!(
                    "no --rrd, --connect, --figures or --report: printing the table only"
                );
            }
            let opts = gazeline_learn::analysis::AnalyzeOptions {
                model,
                baselines: baseline,
                split: gazeline_learn::eval::SplitFilter::parse(&split)?,
                episodes,
                rrd,
                connect,
                figures,
                report,
                layer,
                show_progress: progress,
                device,
            };
            let report = gazeline_learn::analysis::run(&dataset, &opts)
                .with_context(|| format!("analyzing {}", dataset.display()))?;
            out!("{}", gazeline_learn::analysis::render_table(&report));
            Ok(ExitCode::SUCCESS)
        }
        Command::Demo { out, sample_logs } => {
            let summary = gazeline::demo::run(&sample_logs, &out, progress)
                .with_context(|| format!("running the demo into {}", out.display()))?;
            out!("{summary}");
            Ok(ExitCode::SUCCESS)
        }
        Command::Evaluate {
            dataset,
            model,
            split,
            json,
            device,
        } => {
            let split = gazeline_learn::eval::SplitFilter::parse(&split)?;
            let table = gazeline_learn::eval::evaluate_models(&dataset, &model, split, device)
                .with_context(|| format!("evaluating on {}", dataset.display()))?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&table)?);
            } else {
                out!("{}", gazeline_learn::eval::render_table(&table));
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::ProbeHdf5 { file } => {
            // Only a crash matters here: ingest's own read reports the file's errors.
            let clock = gazeline_base::clock::ClockMap::IDENTITY;
            let _ = gazeline_readers::hdf5_episode::probe(&file, &clock);
            Ok(ExitCode::SUCCESS)
        }
        Command::Verify { path, json } => {
            let report = gazeline_pipeline::verify::verify(&path)
                .with_context(|| format!("verifying {}", path.display()))?;
            if json {
                outln!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                out!("{report}");
            }
            Ok(if report.ok() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(2)
            })
        }
    }
}

/// The command line as typed, for provenance (`training.command` in config.json).
fn command_line() -> String {
    let args: Vec<String> = std::env::args().collect();
    let mut parts = vec!["gazeline".to_string()];
    parts.extend(args.into_iter().skip(1));
    parts.join(" ")
}

/// The output folder's lock, held until the command returns (see `gazeline_base::lock`).
fn lock(dir: &std::path::Path, command: &str) -> anyhow::Result<gazeline_base::lock::OutputLock> {
    gazeline_base::lock::OutputLock::acquire(dir, command)
        .with_context(|| format!("locking {} for {command}", dir.display()))
}
