//! The simulator's own tests, independent of any trained model: the synthetic planner's plan
//! replayed in the closed loop does the task, a red apple always carried to one plate is right
//! by chance only, the simulator renders what `synth` wrote, grasps need the apple between the
//! fingers, rollouts ingest as datasets, and runs repeat to the byte.

use gazeline_sim::agent::PlannerReplay;
use gazeline_sim::env::{AppleId, AppleState, Event, Trial, World};
use gazeline_sim::rollout::run_trial;
use gazeline_sim::Config;

mod scripted {
    use super::*;

    /// Every subtask, every seed tried: 24 trials over three run seeds (both source plates
    /// occur: asserted, so the test cannot pass on one kind of scene only).
    #[test]
    fn planner_replay_succeeds_on_every_subtask() {
        let cfg = Config::default();
        let mut plates = [0usize; 2];
        for seed in [1u64, 7, 2025] {
            for index in 0..8 {
                let trial = Trial::new(seed, index);
                plates[trial.scene.green_plate] += 1;
                let run = run_trial(&trial, &mut PlannerReplay::new(cfg.fps), &cfg).unwrap();
                assert_eq!(
                    run.outcome.as_array(),
                    [true; 4],
                    "seed {seed} trial {index}: {:?}",
                    run.outcome
                );
                // Decided by the red release, well inside the time limit.
                assert!(run.outcome.decided);
                assert!(run.steps.len() < cfg.max_steps());
            }
        }
        assert!(plates[0] > 0 && plates[1] > 0, "{plates:?}");
    }

    /// Always carrying the red apple to plate_left is right exactly when the green apple
    /// started there: 40 trials, between 30 % and 70 % (a fair coin leaves that band with
    /// probability 0.017), and the earlier subtasks always succeed.
    #[test]
    fn red_to_one_plate_is_chance() {
        let cfg = Config::default();
        let n = 40;
        let mut red_place = 0;
        for index in 0..n {
            let trial = Trial::new(11, index);
            let run =
                run_trial(&trial, &mut PlannerReplay::red_to_plate(cfg.fps, 0), &cfg).unwrap();
            let o = run.outcome;
            assert!(
                o.green_pick && o.green_place && o.red_pick,
                "trial {index}: {o:?}"
            );
            assert_eq!(o.red_place, trial.scene.green_plate == 0, "trial {index}");
            red_place += usize::from(o.red_place);
        }
        assert!((12..=28).contains(&red_place), "{red_place} of {n}");
    }

    #[test]
    fn the_same_trial_twice_is_the_same_run() {
        let cfg = Config::default();
        let trial = Trial::new(3, 2);
        let a = run_trial(&trial, &mut PlannerReplay::new(cfg.fps), &cfg).unwrap();
        let b = run_trial(&trial, &mut PlannerReplay::new(cfg.fps), &cfg).unwrap();
        assert_eq!(a.steps.len(), b.steps.len());
        for (x, y) in a.steps.iter().zip(&b.steps) {
            assert_eq!(x.state, y.state);
            assert_eq!(x.events, y.events);
        }
        assert_eq!(a.final_world, b.final_world);
    }
}

mod rules {
    use super::*;

    fn close(world: &mut World, trial: &Trial, cfg: &Config) -> Vec<Event> {
        let mut a = [0f32; 10];
        a[9] = 1.0;
        let mut events = Vec::new();
        for _ in 0..3 {
            events.extend(world.apply(&a, &trial.scene, cfg));
        }
        events
    }

    /// Moves the TCP to `p` (possibly over several steps, as the speed limit allows).
    fn go_to(world: &mut World, p: [f64; 3], trial: &Trial, cfg: &Config) {
        for _ in 0..20 {
            let s = world.state();
            let mut a = [0f32; 10];
            for k in 0..3 {
                a[k] = p[k] as f32 - s[k];
            }
            world.apply(&a, &trial.scene, cfg);
        }
        for k in 0..3 {
            assert!(
                (world.tcp_in_base[k] - p[k]).abs() < 1e-5,
                "{:?}",
                world.tcp_in_base
            );
        }
    }

    #[test]
    fn a_grasp_far_from_the_apple_grasps_nothing() {
        let cfg = Config::default();
        let trial = Trial::new(5, 0);
        let g = trial.scene.green_start_in_base;
        let mut world = trial.initial_world();
        // 5 cm beside the apple, at its height: the fingers close on air.
        go_to(&mut world, [g[0], g[1] + 0.05, g[2]], &trial, &cfg);
        let events = close(&mut world, &trial, &cfg);
        assert!(events.is_empty(), "{events:?}");
        assert!(
            (world.closure - 1.0).abs() < 1e-9,
            "closed fully: {}",
            world.closure
        );
        assert_eq!(world.apples, trial.initial_world().apples);
        // 3 cm off (beyond the 2 cm grasp radius): still nothing.
        let mut world = trial.initial_world();
        go_to(&mut world, [g[0] + 0.03, g[1], g[2]], &trial, &cfg);
        assert!(close(&mut world, &trial, &cfg).is_empty());
        // 1 cm off: grasped, and the fingers stop on the apple.
        let mut world = trial.initial_world();
        go_to(&mut world, [g[0] + 0.01, g[1], g[2]], &trial, &cfg);
        assert_eq!(
            close(&mut world, &trial, &cfg),
            vec![Event::Grasped(AppleId::Green)]
        );
        assert!(world.closure < 0.65, "{}", world.closure);
        assert_eq!(world.apples[0], AppleState::Held);
    }

    /// `binary_gripper_at`: a closure target short of the apple's width grasps nothing when it
    /// is the finger position (the paper's action), and closes the gripper on the apple when
    /// it is a command; the apple stays held while the command stays at or above the threshold
    /// and is let go once it drops below.
    #[test]
    fn a_binary_gripper_closes_on_a_command_short_of_the_apple() {
        let trial = Trial::new(5, 0);
        let g = trial.scene.green_start_in_base;
        let short = gazeline_sim::env::touch_closure(trial.scene.apple_radius_m) - 0.05;
        // Step the closure towards `to` (the action is the difference to the current state).
        let steer = |world: &mut World, to: f64, cfg: &Config| {
            let mut events = Vec::new();
            for _ in 0..3 {
                let mut a = [0f32; 10];
                a[9] = (to - world.closure) as f32;
                events.extend(world.apply(&a, &trial.scene, cfg));
            }
            events
        };
        let paper = Config::default();
        let mut world = trial.initial_world();
        go_to(&mut world, [g[0], g[1], g[2]], &trial, &paper);
        assert!(steer(&mut world, short, &paper).is_empty());
        assert!((world.closure - short).abs() < 1e-6, "{}", world.closure);
        assert_eq!(world.apples, trial.initial_world().apples);

        let binary = Config {
            binary_gripper_at: Some(0.3),
            ..Config::default()
        };
        let mut world = trial.initial_world();
        go_to(&mut world, [g[0], g[1], g[2]], &trial, &binary);
        assert_eq!(
            steer(&mut world, short, &binary),
            vec![Event::Grasped(AppleId::Green)]
        );
        assert!(
            world.closure > short && world.closure < 0.65,
            "{}",
            world.closure
        );
        // Held while the command stays above the threshold, even below the apple's width.
        assert!(steer(&mut world, 0.35, &binary).is_empty());
        assert_eq!(world.apples[0], AppleState::Held);
        let released = steer(&mut world, 0.25, &binary);
        assert!(
            matches!(
                released[..],
                [Event::Released {
                    apple: AppleId::Green,
                    ..
                }]
            ),
            "{released:?}"
        );
        assert_eq!(world.closure, 0.0);
    }

    #[test]
    fn a_released_apple_falls_onto_what_is_under_it() {
        let cfg = Config::default();
        let trial = Trial::new(5, 1);
        let g = trial.scene.green_start_in_base;
        let mut world = trial.initial_world();
        go_to(&mut world, g, &trial, &cfg);
        close(&mut world, &trial, &cfg);
        assert_eq!(world.held(), Some(AppleId::Green));
        // Carry it between the plates (off every plate) and let go.
        let p0 = trial.scene.plates_in_base[0];
        let p1 = trial.scene.plates_in_base[1];
        let between = [0.5 * (p0[0] + p1[0]), 0.5 * (p0[1] + p1[1]), 0.15];
        go_to(&mut world, between, &trial, &cfg);
        let mut open = [0f32; 10];
        open[9] = -1.0;
        let events = world.apply(&open, &trial.scene, &cfg);
        assert_eq!(
            events,
            vec![Event::Released {
                apple: AppleId::Green,
                plate: None
            }]
        );
        match world.apples[0] {
            AppleState::Resting {
                center_in_base,
                plate,
            } => {
                assert_eq!(plate, None);
                assert!((center_in_base[2] - trial.scene.apple_radius_m).abs() < 1e-12);
                assert!((center_in_base[0] - between[0]).abs() < 1e-5);
            }
            AppleState::Held => panic!("still held"),
        }
    }

    /// The speed limit: a 1 m jump moves the TCP 0.2 m (1 m/s at 5 Hz).
    #[test]
    fn steps_are_speed_limited_and_stay_in_the_workspace() {
        let cfg = Config::default();
        let trial = Trial::new(5, 2);
        let mut world = trial.initial_world();
        let start = world.tcp_in_base;
        let mut a = [0f32; 10];
        a[1] = 1.0;
        world.apply(&a, &trial.scene, &cfg);
        assert!((world.tcp_in_base[1] - start[1] - 0.2).abs() < 1e-6);
        let mut down = [0f32; 10];
        down[2] = -1.0;
        for _ in 0..5 {
            world.apply(&down, &trial.scene, &cfg);
        }
        assert!((world.tcp_in_base[2] - cfg.workspace_min_m[2]).abs() < 1e-12);
    }
}

mod render_parity {
    use super::*;
    use gazeline_sim::env::{decode_state, encode_state, Eyes};
    use gazeline_sim::rollout::stored_frames;
    use gazeline_synth::render::DynamicState;

    /// The simulator's frames are synth's: for every 12th frame of the recorded synthetic
    /// session `sample_logs/replace_s7_0000` (synth seed 7, session 0), rendering that frame's
    /// state through the simulator (its trial scene, renderer, noise key and encoder) gives
    /// the bytes `synth` wrote. Through the simulator's own 10-d state (f32, roll/pitch/yaw)
    /// the pose is rounded, so the pixels may differ slightly: the mean absolute difference
    /// stays under 0.05 of a level and no more than 0.5 % of the values move by over 64 levels
    /// (a gripper edge shifting by a sub-pixel amount).
    #[test]
    fn rendering_recorded_states_gives_the_frames_synth_wrote() {
        let session = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../sample_logs/replace_s7_0000");
        let plan = gazeline_synth::plan_session(7, 0);
        assert_eq!(plan.session_id(), "replace_s7_0000");
        let trial = Trial::new(7, 0);
        let eyes = Eyes::new(&trial.scene);
        let cfg = Config::default();
        let mut checked = 0;
        for f in plan.frames().iter().step_by(12) {
            let ds = plan.dynamic_state_at(f.t_left_session_s);
            let name = gazeline_synth::frame_file_name(f.frame_index);
            let written = std::fs::read(session.join("camera/left").join(&name)).unwrap();
            let [left, _] = stored_frames(&ds, &trial, &eyes, f.frame_index, cfg.jpeg_quality);
            assert!(left == written, "frame {}: bytes differ", f.frame_index);

            // Through the 10-d state encoding.
            let (tcp, rpy, closure) = decode_state(&encode_state(
                ds.tcp_in_base,
                ds.base_from_tool.to_rpy(),
                ds.closure,
            ));
            let via_state = DynamicState {
                tcp_in_base: tcp,
                base_from_tool: gazeline_base::geometry::Quat::from_rpy(rpy),
                closure,
                ..ds
            };
            let [left2, _] =
                stored_frames(&via_state, &trial, &eyes, f.frame_index, cfg.jpeg_quality);
            let a = image::load_from_memory(&written).unwrap().to_rgb8();
            let b = image::load_from_memory(&left2).unwrap().to_rgb8();
            let diffs: Vec<i32> = a
                .as_raw()
                .iter()
                .zip(b.as_raw())
                .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
                .collect();
            let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
            let big = diffs.iter().filter(|d| **d > 64).count() as f64 / diffs.len() as f64;
            assert!(mean < 0.05, "frame {}: mean {mean}", f.frame_index);
            assert!(big < 0.005, "frame {}: {big}", f.frame_index);
            checked += 1;
        }
        assert!(checked >= 10, "{checked}");
        // The right eye too, on one frame.
        let f = plan.frames()[40];
        let ds = plan.dynamic_state_at(f.t_right_session_s);
        let [_, right] = stored_frames(&ds, &trial, &eyes, f.frame_index, cfg.jpeg_quality);
        let name = gazeline_synth::frame_file_name(f.frame_index);
        assert!(right == std::fs::read(session.join("camera/right").join(name)).unwrap());
    }
}

mod recording {
    use super::*;
    use gazeline_sim::record::{episode_id, ingest_sessions, write_session};

    /// A scripted agent that looks (so frames are rendered and stored).
    #[derive(Clone)]
    struct Looking(PlannerReplay);
    impl gazeline_sim::agent::Agent for Looking {
        fn reset(&mut self, t: &Trial) -> gazeline_sim::Result<()> {
            self.0.reset(t)
        }
        fn act(
            &mut self,
            obs: &gazeline_sim::agent::Observation<'_>,
        ) -> gazeline_sim::Result<gazeline_sim::agent::Decision> {
            let mut d = self.0.act(obs)?;
            d.gaze_left_px = Some([128.0, 100.5]);
            Ok(d)
        }
    }

    /// A rollout written as a session and ingested: one episode, a frame per step, the
    /// simulator's states in the frame table, the subtasks found from its gripper events.
    #[test]
    fn a_rollout_ingests_as_an_episode() {
        let cfg = Config {
            time_limit_s: 20.0,
            ..Config::default()
        };
        let trial = Trial::new(1, 0);
        let run = run_trial(&trial, &mut Looking(PlannerReplay::new(cfg.fps)), &cfg).unwrap();
        assert_eq!(run.outcome.as_array(), [true; 4]);
        let dir = tempfile::tempdir().unwrap();
        let id = episode_id("scripted", 1, 0);
        write_session(&run, &id, cfg.fps, &dir.path().join("sessions").join(&id)).unwrap();
        let out = dir.path().join("dataset");
        let summary = ingest_sessions(
            &dir.path().join("sessions"),
            &out,
            cfg.fps,
            false,
            &Default::default(),
        )
        .unwrap();
        assert!(summary.failures.is_empty(), "{:?}", summary.failures);
        assert_eq!(summary.episodes.len(), 1);
        let table = gazeline_formats::frame_table::read_episode(
            &out.join("episodes").join(format!("{id}.parquet")),
        )
        .unwrap();
        assert_eq!(table.frames.len(), run.steps.len());
        for (f, s) in table.frames.iter().zip(&run.steps) {
            for k in 0..9 {
                assert!(
                    (f.state[k] - s.state[k]).abs() < 1e-5,
                    "frame {} dim {k}",
                    f.frame_index
                );
            }
            assert!((f.state[9] - s.state[9]).abs() <= 0.5 / 255.0 + 1e-6);
            assert_eq!(f.gaze_left_px, Some([128.0, 100.5]));
            assert_eq!(f.image_left, s.jpeg[0]);
        }
        let subtasks: Vec<Option<u8>> = table.frames.iter().map(|f| f.subtask_index).collect();
        assert_eq!(subtasks.first(), Some(&Some(0)));
        assert_eq!(subtasks.last(), Some(&Some(3)));
        // Unlabelled: actions are the state differences, the last one a pad.
        assert!(table.frames.last().unwrap().action_is_pad);
    }

    /// `expert_labels`: every step carries the expert's action, and the ingested episode holds
    /// those actions (not the state differences, none padded), says so in its report, and
    /// splits like training data.
    #[test]
    fn expert_labelled_rollouts_ingest_with_the_experts_actions() {
        let cfg = Config {
            expert_labels: true,
            ..Config::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let mut labels = gazeline_sim::record::ExpertLabels::new();
        let mut runs = Vec::new();
        for index in 0..3 {
            let trial = Trial::new(4, index);
            // The planner's plan acts; the expert only labels.
            let run = run_trial(&trial, &mut Looking(PlannerReplay::new(cfg.fps)), &cfg).unwrap();
            let id = episode_id("labelled", 4, index);
            write_session(&run, &id, cfg.fps, &dir.path().join("sessions").join(&id)).unwrap();
            let actions = gazeline_sim::record::expert_actions(&run).expect("every step labelled");
            assert_eq!(actions.len(), run.steps.len());
            labels.insert(id.clone(), actions);
            runs.push((id, run));
        }
        let out = dir.path().join("dataset");
        let summary =
            ingest_sessions(&dir.path().join("sessions"), &out, cfg.fps, false, &labels).unwrap();
        assert!(summary.failures.is_empty(), "{:?}", summary.failures);
        assert!(summary
            .episodes
            .iter()
            .any(|e| e.split == Some(gazeline_pipeline::split::Side::Train)));
        for (id, run) in &runs {
            let table = gazeline_formats::frame_table::read_episode(
                &out.join("episodes").join(format!("{id}.parquet")),
            )
            .unwrap();
            let mut differs = 0;
            for (f, s) in table.frames.iter().zip(&run.steps) {
                assert_eq!(
                    Some(f.action),
                    s.expert_action,
                    "{id} frame {}",
                    f.frame_index
                );
                assert!(!f.action_is_pad);
                let next_minus_now = s.action;
                differs += usize::from(f.action != next_minus_now);
            }
            assert!(differs > 0, "{id}: the labels are the executed actions");
            let report = gazeline_pipeline::report::EpisodeReport::read(
                &out.join("reports").join(format!("{id}.json")),
            )
            .unwrap();
            assert_eq!(
                report.action_labels.as_deref(),
                Some(gazeline_sim::record::EXPERT_LABEL_SOURCE)
            );
        }
        // A trial that runs to the time limit keeps its last frame too (its camera stamp,
        // Unix time as f64, reads a hair before the last tick: the grid's 1 us slack).
        #[derive(Clone)]
        struct Still;
        impl gazeline_sim::agent::Agent for Still {
            fn reset(&mut self, _: &Trial) -> gazeline_sim::Result<()> {
                Ok(())
            }
            fn act(
                &mut self,
                _: &gazeline_sim::agent::Observation<'_>,
            ) -> gazeline_sim::Result<gazeline_sim::agent::Decision> {
                Ok(gazeline_sim::agent::Decision {
                    gaze_left_px: Some([100.0, 100.0]),
                    ..Default::default()
                })
            }
        }
        let full = Config {
            time_limit_s: 30.0,
            ..cfg.clone()
        };
        let run = run_trial(&Trial::new(4, 9), &mut Still, &full).unwrap();
        assert_eq!(run.steps.len(), full.max_steps());
        let id = episode_id("still", 4, 9);
        let sessions = dir.path().join("still");
        write_session(&run, &id, full.fps, &sessions.join(&id)).unwrap();
        let mut one = gazeline_sim::record::ExpertLabels::new();
        one.insert(
            id.clone(),
            gazeline_sim::record::expert_actions(&run).unwrap(),
        );
        let s = ingest_sessions(
            &sessions,
            &dir.path().join("still_ds"),
            full.fps,
            false,
            &one,
        )
        .unwrap();
        assert!(s.failures.is_empty(), "{:?}", s.failures);
        assert_eq!(s.episodes[0].frames, 150);

        // Labels that do not fit the episode are refused, naming the session.
        let (id, run) = &runs[0];
        let mut short = gazeline_sim::record::ExpertLabels::new();
        short.insert(id.clone(), vec![[0.0; 10]; run.steps.len() - 1]);
        let sessions = dir.path().join("sessions").join(id);
        let s =
            ingest_sessions(&sessions, &dir.path().join("bad"), cfg.fps, false, &short).unwrap();
        let (path, e) = &s.failures[0];
        assert!(
            path.ends_with(id) && e.to_string().contains("relabelled actions"),
            "{e}"
        );
    }
}

mod expert {
    use super::*;
    use gazeline_sim::agent::ExpertAgent;
    use gazeline_sim::expert::Expert;
    use gazeline_sim::success::Outcome;

    /// Steps `world` under the expert until the trial is decided; the outcome and the steps.
    fn finish(world: &mut World, trial: &Trial, outcome: &mut Outcome, cfg: &Config) -> usize {
        let expert = Expert::default();
        for step in 0..cfg.max_steps() {
            let a = expert.action(world, trial);
            for e in world.apply(&a, &trial.scene, cfg) {
                outcome.observe(e, step, trial.scene.green_plate);
            }
            if outcome.decided {
                return step + 1;
            }
        }
        cfg.max_steps()
    }

    /// From the start, over three run seeds (both source plates asserted to occur).
    #[test]
    fn the_expert_does_the_task_in_every_seed() {
        let cfg = Config::default();
        let mut plates = [0usize; 2];
        let mut steps = Vec::new();
        for seed in [1u64, 7, 2025] {
            for index in 0..8 {
                let trial = Trial::new(seed, index);
                plates[trial.scene.green_plate] += 1;
                let run = run_trial(&trial, &mut ExpertAgent::default(), &cfg).unwrap();
                assert_eq!(
                    run.outcome.as_array(),
                    [true; 4],
                    "seed {seed} trial {index}"
                );
                // About a demonstration's length (15-20 s), well inside the limit.
                assert!(run.steps.len() < 100, "{} steps", run.steps.len());
                steps.push(run.steps.len());
            }
        }
        assert!(plates[0] > 0 && plates[1] > 0, "{plates:?}");
        println!(
            "expert: {}-{} steps",
            steps.iter().min().unwrap(),
            steps.iter().max().unwrap()
        );
    }

    /// The states a policy gets itself into: closed on air 2.5 cm beside the apple, the green
    /// apple dropped on the table, the red apple picked first. The expert opens, goes back
    /// and finishes the task from each.
    #[test]
    fn the_expert_recovers_from_a_policys_mistakes() {
        let cfg = Config::default();
        for index in 0..6 {
            let trial = Trial::new(9, index);
            let g = trial.scene.green_start_in_base;
            let r = trial.scene.red_start_in_base;
            let mut outcome = Outcome::default();
            let observe = |o: &mut Outcome, events: Vec<Event>| {
                for e in events {
                    o.observe(e, 0, trial.scene.green_plate);
                }
            };
            let mut close = [0f32; 10];
            close[9] = 1.0;
            let mut open = [0f32; 10];
            open[9] = -1.0;
            let goto = |w: &mut World, p: [f64; 3]| {
                for _ in 0..10 {
                    let s = w.state();
                    let mut a = [0f32; 10];
                    for k in 0..3 {
                        a[k] = p[k] as f32 - s[k];
                    }
                    w.apply(&a, &trial.scene, &cfg);
                }
            };

            // Closed on air beside the green apple.
            let mut w = trial.initial_world();
            goto(&mut w, [g[0] + 0.025, g[1], g[2]]);
            for _ in 0..3 {
                assert!(w.apply(&close, &trial.scene, &cfg).is_empty());
            }
            let steps = finish(&mut w, &trial, &mut outcome, &cfg);
            assert_eq!(outcome.as_array(), [true; 4], "trial {index}, missed grasp");
            assert!(steps < 120, "{steps}");

            // Green grasped, then dropped on the table beside the plates.
            let mut outcome = Outcome::default();
            let mut w = trial.initial_world();
            goto(&mut w, g);
            for _ in 0..3 {
                observe(&mut outcome, w.apply(&close, &trial.scene, &cfg));
            }
            goto(&mut w, [0.3, -0.35, g[2] + 0.01]);
            for _ in 0..3 {
                observe(&mut outcome, w.apply(&open, &trial.scene, &cfg));
            }
            assert!(
                matches!(w.apples[0], AppleState::Resting { plate: None, .. }),
                "{:?}",
                w.apples[0]
            );
            finish(&mut w, &trial, &mut outcome, &cfg);
            assert_eq!(
                outcome.as_array(),
                [true; 4],
                "trial {index}, dropped apple"
            );

            // The red apple picked first: it goes back, then the task.
            let mut outcome = Outcome::default();
            let mut w = trial.initial_world();
            goto(&mut w, r);
            for _ in 0..3 {
                observe(&mut outcome, w.apply(&close, &trial.scene, &cfg));
            }
            assert_eq!(w.held(), Some(AppleId::Red));
            finish(&mut w, &trial, &mut outcome, &cfg);
            assert_eq!(outcome.as_array(), [true; 4], "trial {index}, red first");
        }
    }
}
