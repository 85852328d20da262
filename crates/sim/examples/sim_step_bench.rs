//! One closed-loop step against the 5 Hz budget (200 ms): render both eyes and store them as
//! the dataset does (JPEG, decoded back), the gaze predictor's incremental step, the crops and
//! the policy's incremental step with Algorithm 1, and the world update; timed separately over
//! whole trials, the Transformer's KV cache growing as it does in a trial.
//!
//! ```sh
//! cargo run --release -p gazeline-sim --example sim_step_bench -- \
//!     sample_logs/models/gaze_transformer sample_logs/models/policy_transformer [TRIALS] [STEPS] [no-exclusion]
//! ```
//! `RAYON_NUM_THREADS` sets the threads (the renderer draws the two eyes in parallel). With
//! `no-exclusion` every step is kept, so the Transformer's KV cache grows to STEPS (the worst
//! case for the networks' time).

use std::path::PathBuf;
use std::time::Instant;

use gazeline_sim::agent::{Agent, ModelAgent, Observation};
use gazeline_sim::env::{Eyes, Trial};
use gazeline_sim::rollout::observe;
use gazeline_sim::Config;

fn stats(name: &str, v: &mut [f64]) {
    v.sort_by(f64::total_cmp);
    let n = v.len().max(1);
    let mean = v.iter().sum::<f64>() / n as f64;
    let q = |p: f64| v[((p * (n - 1) as f64).round() as usize).min(n - 1)];
    println!(
        "{name:<34} mean {mean:7.2} ms  median {:7.2}  p95 {:7.2}  max {:7.2}",
        q(0.5),
        q(0.95),
        q(1.0)
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let gaze = PathBuf::from(
        args.first()
            .map_or("sample_logs/models/gaze_transformer", |s| s),
    );
    let policy = PathBuf::from(
        args.get(1)
            .map_or("sample_logs/models/policy_transformer", |s| s),
    );
    let trials: usize = args.get(2).map_or(Ok(3), |s| s.parse())?;
    let steps: usize = args.get(3).map_or(Ok(75), |s| s.parse())?;
    let exclusion = args.get(4).map(String::as_str) != Some("no-exclusion");
    let cfg = Config::default();
    let mut agent = ModelAgent::load(&gaze, &policy, candle_core::Device::Cpu, exclusion, None)?;
    let (mut t_trace, mut t_render, mut t_nets, mut t_apply, mut t_total) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut excluded = 0usize;
    for index in 0..trials {
        let trial = Trial::new(9000, index);
        let t0 = Instant::now();
        let eyes = Eyes::new(&trial.scene);
        t_trace.push(t0.elapsed().as_secs_f64() * 1e3);
        agent.reset(&trial)?;
        let mut world = trial.initial_world();
        for step in 0..steps {
            let t0 = Instant::now();
            let (_, images) = observe(&world, &trial, &eyes, step, &cfg)?;
            let t1 = Instant::now();
            let decision = agent.act(&Observation {
                step,
                state: world.state(),
                frames: Some([&images[0], &images[1]]),
                trial: &trial,
                world: &world,
            })?;
            let t2 = Instant::now();
            world.apply(&decision.action, &trial.scene, &cfg);
            let t3 = Instant::now();
            excluded += usize::from(decision.excluded);
            t_render.push((t1 - t0).as_secs_f64() * 1e3);
            t_nets.push((t2 - t1).as_secs_f64() * 1e3);
            t_apply.push((t3 - t2).as_secs_f64() * 1e3);
            t_total.push((t3 - t0).as_secs_f64() * 1e3);
        }
    }
    println!(
        "{trials} trials x {steps} steps, threads {}, {excluded} steps excluded",
        rayon::current_num_threads()
    );
    stats("per trial: trace static layer", &mut t_trace);
    stats("render 2 eyes + JPEG round trip", &mut t_render);
    stats("gaze + crops + policy (Alg. 1)", &mut t_nets);
    stats("world update", &mut t_apply);
    stats("one step, total (budget 200 ms)", &mut t_total);
    Ok(())
}
