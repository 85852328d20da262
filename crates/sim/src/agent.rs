//! What acts in the world: the trained networks under Algorithm 1, or a scripted operator.
//!
//! Both see the same [`Observation`]; the scripted agents may also read the world's privileged
//! facts (the trial's plan), which is what makes them a test of the simulator rather than of a
//! model.

use std::path::Path;

use candle_core::{Device, Tensor};
use image::RgbImage;

use gazeline_base::error::Error;
use gazeline_export::images::global_image;
use gazeline_learn::train::data::crop;
use gazeline_nn::config::Net;
use gazeline_nn::gaze::GazeStream;
use gazeline_nn::io::Model;
use gazeline_nn::mdn::{norm_to_px, px_to_norm, Mixture};
use gazeline_nn::policy::PolicyStream;
use gazeline_nn::{GazePredictor, PolicyPredictor};
use gazeline_synth::trajectory::Trajectory;

use crate::env::{encode_state, Trial, World};
use crate::expert::Expert;
use crate::Result;

/// What an agent sees at one step.
pub struct Observation<'a> {
    pub step: usize,
    /// The dataset's 10-d state (not z-scored).
    pub state: [f32; 10],
    /// Both eyes' stored frames as the dataset holds them (JPEG decoded), RGB8; `None` when
    /// the agent said it does not look ([`Agent::needs_frames`]).
    pub frames: Option<[&'a RgbImage; 2]>,
    pub trial: &'a Trial,
    /// The world itself: privileged, for the scripted agents only (a model agent sees the
    /// state and the frames).
    pub world: &'a World,
}

/// What an agent decided at one step.
#[derive(Debug, Clone, Default)]
pub struct Decision {
    /// `a_t = s_{t+1} - s_t` in state units (not z-scored).
    pub action: [f32; 10],
    /// Where the agent looked (pixels of the stored left frame); `None` for agents without eyes.
    pub gaze_left_px: Option<[f32; 2]>,
    /// Algorithm 1 deleted this step from the sequences.
    pub excluded: bool,
    /// p_t and r_t of the policy (`None` for scripted agents).
    pub p: Option<f32>,
    pub r: Option<f32>,
    /// The gaze Transformer's last-layer attention row over the steps kept so far.
    pub attention: Option<Vec<f32>>,
}

/// One controller for a whole trial.
pub trait Agent {
    /// Forget everything: a new trial starts.
    fn reset(&mut self, trial: &Trial) -> Result<()>;
    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision>;
    /// Whether the agent looks at the frames; a blind scripted agent skips the rendering.
    fn needs_frames(&self) -> bool {
        true
    }
}

/// The paper's system: a gaze predictor and a policy predictor, stepped incrementally (KV
/// cache / LSTM state), with Algorithm 1's exclusion.
#[derive(Debug, Clone)]
pub struct ModelAgent {
    gaze: GazePredictor,
    policy: PolicyPredictor,
    device: Device,
    /// `Some(C)`: exclusion on with threshold C.
    threshold: Option<f32>,
    streams: Option<(GazeStream, PolicyStream)>,
}

fn load_net(dir: &Path, device: &Device, want: Net) -> Result<Model> {
    let model = gazeline_nn::io::load(dir, device)?;
    if model.config().net != want {
        return Err(Error::invalid(
            dir,
            format!(
                "holds a {} network, expected a {} network",
                model.config().net.as_str(),
                want.as_str()
            ),
        )
        .into());
    }
    Ok(model)
}

impl ModelAgent {
    /// Load the two model folders. `exclusion`: Algorithm 1 on; `threshold`: C (default the
    /// policy's `transition_threshold`).
    pub fn load(
        gaze_dir: &Path,
        policy_dir: &Path,
        device: Device,
        exclusion: bool,
        threshold: Option<f32>,
    ) -> Result<ModelAgent> {
        let Model::Gaze(gaze) = load_net(gaze_dir, &device, Net::Gaze)? else {
            unreachable!("load_net checked the kind")
        };
        let Model::Policy(policy) = load_net(policy_dir, &device, Net::Policy)? else {
            unreachable!("load_net checked the kind")
        };
        for (dir, size) in [
            (gaze_dir, gaze.config().image_size),
            (policy_dir, policy.config().image_size),
        ] {
            if size != gazeline_learn::train::data::FOVEA_SIDE_PX as usize {
                return Err(Error::invalid(
                    dir,
                    format!(
                        "image_size {size}: the simulator makes 64x64 inputs, as training does"
                    ),
                )
                .into());
            }
        }
        let c = threshold.unwrap_or(policy.config().transition_threshold as f32);
        Ok(ModelAgent {
            gaze,
            policy,
            device,
            threshold: exclusion.then_some(c),
            streams: None,
        })
    }

    pub fn gaze(&self) -> &GazePredictor {
        &self.gaze
    }

    pub fn policy(&self) -> &PolicyPredictor {
        &self.policy
    }
}

/// RGB8 HWC images to one f32 CHW tensor `[n, 3, S, S]` in [0, 1] (the layout of training's
/// batches).
fn chw_tensor(images: &[&[u8]], side: usize, device: &Device) -> candle_core::Result<Tensor> {
    let mut v = Vec::with_capacity(images.len() * 3 * side * side);
    for hwc in images {
        for c in 0..3 {
            for p in 0..side * side {
                v.push(f32::from(hwc.get(p * 3 + c).copied().unwrap_or(0)) / 255.0);
            }
        }
    }
    Tensor::from_vec(v, (images.len(), 3, side, side), device)
}

impl Agent for ModelAgent {
    fn reset(&mut self, _trial: &Trial) -> Result<()> {
        let like = Tensor::zeros(1, candle_core::DType::F32, &self.device)?;
        self.streams = Some((self.gaze.start(1, &like)?, self.policy.start(&like)?));
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision> {
        if self.streams.is_none() {
            self.reset(obs.trial)?;
        }
        let Some((gaze_stream, policy_stream)) = self.streams.as_mut() else {
            unreachable!("reset above")
        };
        let Some(frames) = obs.frames else {
            return Err(gazeline_base::error::Error::Usage(
                "the model agent needs the rendered frames".to_string(),
            )
            .into());
        };
        let side = self.gaze.config().image_size;
        // Gaze: both eyes' global images.
        let globals = [global_image(frames[0]), global_image(frames[1])];
        let images = chw_tensor(&[&globals[0], &globals[1]], side, &self.device)?.unsqueeze(0)?;
        let saved_gaze = gaze_stream.clone();
        let (mdn, rows) = self.gaze.step(&images, gaze_stream)?;
        let raw: Vec<f32> = mdn.flatten_all()?.to_vec1()?;
        let gcfg = self.gaze.config();
        let gaze_norm = Mixture::from_raw(&raw, gcfg.mdn_components).readout(gcfg.gaze_readout);
        let [w, h] = self.policy.config().frame_size;
        let gaze_px = norm_to_px(gaze_norm, w, h);
        let attention = match rows.last() {
            Some(row) => Some(row.flatten_all()?.to_vec1::<f32>()?),
            None => None,
        };

        // Policy: foveae at the predicted gaze (the right eye's crop at the left-eye gaze, as
        // training does for sessions without a right-eye gaze), gaze, z-scored state.
        let foveae = [
            crop(frames[0], Some(gaze_px)),
            crop(frames[1], Some(gaze_px)),
        ];
        let crops = chw_tensor(&[&foveae[0], &foveae[1]], side, &self.device)?;
        let pcfg = self.policy.config();
        let n = &pcfg.normalization;
        let g = px_to_norm(gaze_px, w, h);
        let gaze_t = Tensor::from_vec(g.to_vec(), 2, &self.device)?;
        let z: Vec<f32> = (0..10)
            .map(|k| (obs.state[k] - n.state_mean[k]) / n.state_std[k])
            .collect();
        let state_t = Tensor::from_vec(z, 10, &self.device)?;
        let step = self
            .policy
            .step(&crops, &gaze_t, &state_t, policy_stream, self.threshold)?;
        if step.excluded {
            // Algorithm 1 deletes g_t from the gaze predictor's sequence too.
            *gaze_stream = saved_gaze;
        }
        let mut action = [0f32; 10];
        for k in 0..10 {
            action[k] = step.action[k] * n.action_std[k] + n.action_mean[k];
        }
        Ok(Decision {
            action,
            gaze_left_px: Some(gaze_px),
            excluded: step.excluded,
            p: Some(step.p),
            r: step.r,
            attention,
        })
    }
}

/// A scripted operator that replays the synthetic planner's plan for the trial's scene: at
/// step t it commands the planner's state at t + 1, `a_t = s_plan(t+1) - s_t` (tracking, so a
/// clamped step is caught up). Where the red apple goes can be overridden
/// ([`PlannerReplay::red_to_plate`]); nothing else about the plan changes.
#[derive(Debug, Clone)]
pub struct PlannerReplay {
    red_to: Option<usize>,
    plan: Option<(Trajectory, Option<Trajectory>, f64)>,
    fps: u32,
}

impl PlannerReplay {
    /// The planner's own plan: the red apple goes where the green one was.
    pub fn new(fps: u32) -> PlannerReplay {
        PlannerReplay {
            red_to: None,
            plan: None,
            fps,
        }
    }

    /// The same plan, but the red apple is always carried to source plate `plate` (0 or 1),
    /// whichever plate held the green apple: right in about half of the trials (chance).
    pub fn red_to_plate(fps: u32, plate: usize) -> PlannerReplay {
        PlannerReplay {
            red_to: Some(plate),
            plan: None,
            fps,
        }
    }

    /// The planner's state at `t_s`: the true plan before the red grasp starts, the redirected
    /// one after (both are drawn from the same random stream, so their timings and every
    /// waypoint before the red carry are identical and the switch is seamless).
    fn target_at(&self, t_s: f64) -> Option<[f32; 10]> {
        let (truth, redirected, t_switch) = self.plan.as_ref()?;
        let traj = match redirected {
            Some(r) if t_s >= *t_switch => r,
            _ => truth,
        };
        let (p, q) = traj.tcp_at(t_s);
        Some(encode_state(p, q.to_rpy(), traj.gripper_closure_at(t_s)))
    }
}

impl Agent for PlannerReplay {
    fn reset(&mut self, trial: &Trial) -> Result<()> {
        let redirected = self.red_to.map(|plate| {
            let mut scene = trial.scene.clone();
            let p = scene.plates_in_base[plate];
            // The green apple's start offset on its plate, moved to `plate`.
            let g = trial.scene.green_start_in_base;
            let own = trial.scene.plates_in_base[trial.scene.green_plate];
            scene.green_start_in_base = [p[0] + g[0] - own[0], p[1] + g[1] - own[1], g[2]];
            scene.green_plate = plate;
            Trajectory::sample(
                &scene,
                &mut gazeline_base::rng::Rng::stream(trial.session_seed, "trajectory"),
            )
        });
        let t_switch = trial.trajectory.grasps[1].t_close_s;
        self.plan = Some((trial.trajectory.clone(), redirected, t_switch));
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision> {
        if self.plan.is_none() {
            self.reset(obs.trial)?;
        }
        let t_next = (obs.step + 1) as f64 / f64::from(self.fps);
        let target = self.target_at(t_next).unwrap_or(obs.state);
        let mut action = [0f32; 10];
        for k in 0..10 {
            action[k] = target[k] - obs.state[k];
        }
        Ok(Decision {
            action,
            ..Decision::default()
        })
    }

    fn needs_frames(&self) -> bool {
        false
    }
}

/// The state-feedback operator of [`crate::expert`] as an agent: blind (it reads the world),
/// so its trials skip the rendering.
#[derive(Debug, Clone, Default)]
pub struct ExpertAgent {
    pub expert: Expert,
}

impl Agent for ExpertAgent {
    fn reset(&mut self, _trial: &Trial) -> Result<()> {
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision> {
        Ok(Decision {
            action: self.expert.action(obs.world, obs.trial),
            ..Decision::default()
        })
    }

    fn needs_frames(&self) -> bool {
        false
    }
}
