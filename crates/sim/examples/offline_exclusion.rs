//! How many steps Algorithm 1 excludes on recorded demonstrations (offline, with the human gaze
//! as training feeds it), to set beside what it excludes in the closed loop.
//!
//! ```sh
//! gazeline ingest sample_logs --out /tmp/sample_ds
//! cargo run --release -p gazeline-sim --example offline_exclusion -- /tmp/sample_ds sample_logs/models/policy_transformer
//! ```

use std::path::PathBuf;

use gazeline_learn::train::batch::Batch;
use gazeline_learn::train::data::{load_dataset, LoadOptions};
use gazeline_nn::io::Model;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dataset = PathBuf::from(args.first().ok_or("usage: DATASET POLICY_DIR")?);
    let policy = PathBuf::from(args.get(1).ok_or("usage: DATASET POLICY_DIR")?);
    let dev = candle_core::Device::Cpu;
    let Model::Policy(model) = gazeline_nn::io::load(&policy, &dev)? else {
        return Err("not a policy model".into());
    };
    let eps = load_dataset(
        &dataset,
        LoadOptions {
            fovea: true,
            encoded: false,
        },
        None,
    )?;
    let (mut steps, mut excluded) = (0usize, 0usize);
    let (mut sum_p, mut sum_r, mut n_r) = (0f64, 0f64, 0usize);
    for ep in &eps {
        let b = Batch::new(&[ep], model.config(), &dev)?;
        let trace = model.execute(
            &b.images.squeeze(0)?,
            &b.gaze_input.squeeze(0)?,
            &b.state.squeeze(0)?,
        )?;
        println!(
            "{}: {} of {} steps excluded",
            ep.id,
            trace.excluded.len(),
            ep.len()
        );
        steps += ep.len();
        excluded += trace.excluded.len();
        sum_p += trace.p.iter().map(|p| f64::from(*p)).sum::<f64>();
        for r in trace.r.iter().flatten() {
            sum_r += f64::from(*r);
            n_r += 1;
        }
    }
    println!(
        "all: {excluded} of {steps} steps excluded ({:.1} %); mean p {:.3}, mean r {:.3}",
        100.0 * excluded as f64 / steps.max(1) as f64,
        sum_p / steps.max(1) as f64,
        sum_r / n_r.max(1) as f64
    );
    Ok(())
}
