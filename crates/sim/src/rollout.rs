//! One trial from its seeded start to success or the time limit, and many trials in parallel.
//!
//! The step order (Algorithm 1 as gazeline trains it): render s_t into both eyes, store the
//! frames as the dataset does (JPEG at synth's quality, decoded back), let the agent act on
//! them (gaze from the global images, foveae at that gaze, policy), then apply a_t. The
//! fovea at step t is paired with gaze_t and s_t, as in the training data (the paper's
//! pseudocode appends f_{t-1}; its training pairs f_t with s_t, and so do we).

use rayon::prelude::*;

use gazeline_base::error::Error;
use gazeline_export::images::decode_rgb8;
use gazeline_synth::render::{encode_jpeg, DynamicState};

use crate::agent::{Agent, Observation};
use crate::env::{Event, Eyes, Trial, World};
use crate::expert::Expert;
use crate::success::Outcome;
use crate::{Config, Result};

/// What happened at one step.
#[derive(Debug, Clone)]
pub struct StepRecord {
    pub step: usize,
    /// s_t, before acting.
    pub state: [f32; 10],
    /// The commanded a_t (state units).
    pub action: [f32; 10],
    pub gaze_left_px: Option<[f32; 2]>,
    pub excluded: bool,
    pub p: Option<f32>,
    pub r: Option<f32>,
    /// The gaze Transformer's last-layer attention row (over the kept steps).
    pub attention: Option<Vec<f32>>,
    pub events: Vec<Event>,
    /// Where both apples were at s_t (base frame, m).
    pub apples_in_base: [[f64; 3]; 2],
    /// The stored frames of s_t (JPEG), left then right.
    pub jpeg: [Vec<u8>; 2],
    /// What the state-feedback operator would have done at s_t ([`Config::expert_labels`]).
    pub expert_action: Option<[f32; 10]>,
}

/// One finished trial.
#[derive(Debug, Clone)]
pub struct TrialRun {
    pub trial: Trial,
    pub outcome: Outcome,
    pub steps: Vec<StepRecord>,
    /// The world after the last step.
    pub final_world: World,
}

/// The stored frames (JPEG, left then right) of frame `step` of a trial showing `state`: the
/// renderer, noise keys and encoder `synth` writes a session's frames with.
pub fn stored_frames(
    state: &DynamicState,
    trial: &Trial,
    eyes: &Eyes,
    step: u64,
    jpeg_quality: u8,
) -> [Vec<u8>; 2] {
    let keys = [trial.noise_key(step, 0), trial.noise_key(step, 1)];
    let rgb = eyes.render(state, keys);
    let (w, h) = (eyes.width_px, eyes.height_px);
    rgb.map(|frame| encode_jpeg(&frame, w, h, jpeg_quality))
}

/// Render the world as the dataset stores it: both eyes' JPEG bytes and their decoded images.
pub fn observe(
    world: &World,
    trial: &Trial,
    eyes: &Eyes,
    step: usize,
    cfg: &Config,
) -> Result<([Vec<u8>; 2], [image::RgbImage; 2])> {
    let jpeg = stored_frames(
        &world.dynamic_state(),
        trial,
        eyes,
        step as u64,
        cfg.jpeg_quality,
    );
    let (w, h) = (eyes.width_px, eyes.height_px);
    let mut images = Vec::with_capacity(2);
    for bytes in &jpeg {
        let img = decode_rgb8(bytes, w, h).map_err(|e| {
            Error::Usage(format!(
                "trial {}: a rendered frame does not decode: {e}",
                trial.index
            ))
        })?;
        images.push(img);
    }
    let [l, r]: [image::RgbImage; 2] = images
        .try_into()
        .unwrap_or_else(|_| unreachable!("two eyes were decoded"));
    Ok((jpeg, [l, r]))
}

/// Run one trial with `agent` (reset first).
pub fn run_trial(trial: &Trial, agent: &mut dyn Agent, cfg: &Config) -> Result<TrialRun> {
    agent.reset(trial)?;
    let eyes = agent.needs_frames().then(|| Eyes::new(&trial.scene));
    let mut world = trial.initial_world();
    let mut outcome = Outcome::default();
    let mut steps = Vec::with_capacity(cfg.max_steps());
    for step in 0..cfg.max_steps() {
        let (jpeg, images) = match &eyes {
            Some(eyes) => {
                let (jpeg, images) = observe(&world, trial, eyes, step, cfg)?;
                (jpeg, Some(images))
            }
            None => (Default::default(), None),
        };
        let state = world.state();
        let apples_in_base = [
            world.apple_in_base(crate::env::AppleId::Green),
            world.apple_in_base(crate::env::AppleId::Red),
        ];
        let decision = agent.act(&Observation {
            step,
            state,
            frames: images.as_ref().map(|[l, r]| [l, r]),
            trial,
            world: &world,
        })?;
        let expert_action = cfg
            .expert_labels
            .then(|| Expert::default().action(&world, trial));
        let events = world.apply(&decision.action, &trial.scene, cfg);
        for e in &events {
            outcome.observe(*e, step, trial.scene.green_plate);
        }
        steps.push(StepRecord {
            step,
            state,
            action: decision.action,
            gaze_left_px: decision.gaze_left_px,
            excluded: decision.excluded,
            p: decision.p,
            r: decision.r,
            attention: decision.attention,
            events,
            apples_in_base,
            jpeg,
            expert_action,
        });
        if outcome.decided {
            break;
        }
    }
    Ok(TrialRun {
        trial: trial.clone(),
        outcome,
        steps,
        final_world: world,
    })
}

/// Run trials `0..n` of `seed` with clones of `agent`, in parallel; `each` sees every finished
/// trial (to write it and drop its frames) and its result is kept, in trial order. Outputs do
/// not depend on the thread count: each trial is a function of `(seed, index)` alone.
pub fn run_trials<A, T, F>(agent: &A, seed: u64, n: usize, cfg: &Config, each: F) -> Result<Vec<T>>
where
    A: Agent + Clone + Send + Sync,
    T: Send,
    F: Fn(TrialRun) -> Result<T> + Sync,
{
    (0..n)
        .into_par_iter()
        .map_init(
            || agent.clone(),
            |a, index| {
                let trial = Trial::new(seed, index);
                let run = run_trial(&trial, a, cfg)?;
                each(run)
            },
        )
        .collect()
}
