//! Table I's metrics on hand-made episodes, against values worked out here by hand: the
//! successful-gaze check at the paper's frame (the red apple's grasp, the first frame of
//! red_place) and at gazeline's two other frames, and the pixel distance's mean and SD.
//!
//! The scene: plates `left` (60, 180) and `middle` (128, 180) are the source plates, `right`
//! (200, 180) the target; the green apple started on `left`.

use std::collections::BTreeMap;

use gazeline_learn::eval::{self, CheckFrame};
use gazeline_learn::train::data::TrainEpisode;
use gazeline_session::annotations::SceneFacts;

const SUBTASKS: [&str; 4] = ["green_pick", "green_place", "red_pick", "red_place"];

fn scene() -> SceneFacts {
    SceneFacts {
        plate_centers_left_px: BTreeMap::from([
            ("left".to_string(), [60.0, 180.0]),
            ("middle".to_string(), [128.0, 180.0]),
            ("right".to_string(), [200.0, 180.0]),
        ]),
        source_plates: vec!["left".into(), "middle".into()],
        green_plate: "left".into(),
        target_plate: "right".into(),
    }
}

/// An episode with these human gaze points, whose red_place starts at `red_place` (the other
/// three subtasks share the frames before it); no labels and no scene when `red_place` is None.
fn episode(id: &str, human: &[Option<[f32; 2]>], red_place: Option<usize>) -> TrainEpisode {
    let n = human.len();
    let subtask_index = (0..n)
        .map(|t| {
            red_place.map(|r| match t {
                t if t >= r => 3,
                t if t >= 2 * r / 3 => 2,
                t if t >= r / 3 => 1,
                _ => 0,
            })
        })
        .collect();
    TrainEpisode {
        id: id.into(),
        split: None,
        fps: 5,
        frame_size: [256, 256],
        global: vec![[Vec::new(), Vec::new()]; n],
        fovea: Vec::new(),
        gaze_px: human.to_vec(),
        state: vec![[0.0; 10]; n],
        action: vec![[0.0; 10]; n],
        action_is_pad: vec![false; n],
        subtask_index,
        subtask_names: SUBTASKS.map(String::from).to_vec(),
        encoded: Vec::new(),
        scene: red_place.map(|_| scene()),
        sha256: String::new(),
    }
}

/// The model's gaze: the human's moved by `(dx, dy)`, with `over` replacing some frames.
fn model(
    human: &[Option<[f32; 2]>],
    dx: f32,
    dy: f32,
    over: &[(usize, [f32; 2])],
) -> Vec<[f32; 2]> {
    let mut m: Vec<[f32; 2]> = human
        .iter()
        .map(|h| h.map_or([0.0, 0.0], |[x, y]| [x + dx, y + dy]))
        .collect();
    for &(t, p) in over {
        m[t] = p;
    }
    m
}

/// Episode A: 10 frames, red_place from frame 6 (t*). The human is on `left` at t*
/// ((62, 178), 2.8 px from it) and exactly on it at frame 8; the model is 5 px off the human
/// (a 3-4-5 step) everywhere but frame 8, where it sits at (96, 228): 60 px from the human,
/// 57.7 px from `middle` and 60 px from `left`, so `middle`.
fn episode_a() -> (TrainEpisode, Vec<[f32; 2]>) {
    let human = [
        [200.0, 60.0],
        [190.0, 70.0],
        [180.0, 80.0],
        [170.0, 90.0],
        [160.0, 100.0],
        [150.0, 110.0],
        [62.0, 178.0],
        [62.0, 178.0],
        [60.0, 180.0],
        [200.0, 100.0],
    ]
    .map(Some);
    let m = model(&human, 3.0, 4.0, &[(8, [96.0, 228.0])]);
    (episode("a", &human, Some(6)), m)
}

/// Episode B: 8 frames, red_place from frame 5 (t*), where the human gaze is lost (a blink)
/// and the model looks at (120, 175): 8.6 px from `middle`. Frame 6: human (100, 180), 28 px
/// from `middle` and 40 from `left`; model 10 px off (a 6-8-10 step). Frame 7: human (70, 180),
/// on `left` (10 px); model 5 px off. Frame 2 has no human gaze either.
fn episode_b() -> (TrainEpisode, Vec<[f32; 2]>) {
    let p = |x, y| Some([x, y]);
    let human = [
        p(200.0, 60.0),
        p(190.0, 70.0),
        None,
        p(170.0, 90.0),
        p(160.0, 100.0),
        None,
        p(100.0, 180.0),
        p(70.0, 180.0),
    ];
    let m = model(
        &human,
        3.0,
        4.0,
        &[(5, [120.0, 175.0]), (6, [106.0, 188.0])],
    );
    (episode("b", &human, Some(5)), m)
}

/// Episode C: 4 frames, no labels and no scene; the model is 10 px off the human everywhere.
fn episode_c() -> (TrainEpisode, Vec<[f32; 2]>) {
    let human = [
        [100.0, 100.0],
        [110.0, 100.0],
        [120.0, 100.0],
        [130.0, 100.0],
    ]
    .map(Some);
    let m = model(&human, 6.0, 8.0, &[]);
    (episode("c", &human, None), m)
}

#[test]
fn check_frames_by_hand() {
    let (a, ma) = episode_a();
    let at = |ep, m: &[[f32; 2]], f| eval::success_check_at(ep, m, f).unwrap();
    // A: t* is red_place's first frame; the model (65, 182) is on `left`, so is the human.
    let g = at(&a, &ma, CheckFrame::Grasp);
    assert_eq!(g.frame, 6);
    assert_eq!(
        (g.model_plate.as_str(), g.human_plate.as_deref()),
        ("left", Some("left"))
    );
    assert!(g.succeeded());
    assert_eq!(eval::success_check(&a, &ma), Some(g));
    // Nearest: frame 8 (the human 0 px from `left`), where the model is on `middle`.
    let n = at(&a, &ma, CheckFrame::Nearest);
    assert_eq!((n.frame, n.model_plate.as_str()), (8, "middle"));
    assert!(!n.succeeded());
    // First look: the first red_place frame with the human nearer `left`: frame 6.
    assert_eq!(at(&a, &ma, CheckFrame::FirstLook).frame, 6);

    let (b, mb) = episode_b();
    // B: at t* (frame 5) the human gaze is invalid and the model looks at `middle`.
    let g = at(&b, &mb, CheckFrame::Grasp);
    assert_eq!(g.frame, 5);
    assert_eq!(
        (g.model_plate.as_str(), g.human_plate.as_deref()),
        ("middle", None)
    );
    assert!(!g.succeeded());
    // Nearest and first look both at frame 7 (10 px from `left`; frame 6 is nearer `middle`).
    for f in [CheckFrame::Nearest, CheckFrame::FirstLook] {
        let c = at(&b, &mb, f);
        assert_eq!((c.frame, c.model_plate.as_str()), (7, "left"), "{f:?}");
        assert_eq!(c.human_plate.as_deref(), Some("left"));
    }

    // C has no scene annotation: no check at any frame.
    let (c, mc) = episode_c();
    for f in CheckFrame::ALL {
        assert_eq!(eval::success_check_at(&c, &mc, f), None, "{f:?}");
    }
}

#[test]
fn table_i_by_hand() {
    let (a, ma) = episode_a();
    let (b, mb) = episode_b();
    let (c, mc) = episode_c();
    let m = eval::gaze_metrics(&[&a, &b, &c], &[ma, mb, mc]);
    // Distances over the 20 frames with human gaze (A 10, B 6, C 4): fourteen of 5 px (A 9,
    // B 5), five of 10 px (B 1, C 4) and one of 60 px (A frame 8). Sum 70 + 50 + 60 = 180,
    // mean 9; variance (14 * 16 + 5 * 1 + 51^2) / 20 = 2830 / 20 = 141.5.
    assert_eq!((m.episodes, m.frames), (3, 20));
    assert!(
        (m.distance_mean_px - 9.0).abs() < 1e-9,
        "{}",
        m.distance_mean_px
    );
    assert!(
        (m.distance_sd_px - 141.5f64.sqrt()).abs() < 1e-9,
        "{}",
        m.distance_sd_px
    );
    // At t*: A passes, B fails: 1 of 2. The human gaze is valid at t* in A only, on `left`.
    assert_eq!(
        (m.success_episodes, m.success_count, m.success_rate),
        (2, 1, Some(0.5))
    );
    assert_eq!(
        (
            m.human_success_episodes,
            m.human_success_count,
            m.human_success_rate
        ),
        (1, 1, Some(1.0))
    );
    // Nearest frame: A fails (frame 8), B passes (frame 7). First look: both pass.
    assert_eq!(
        (m.nearest_episodes, m.nearest_count, m.nearest_rate),
        (2, 1, Some(0.5))
    );
    assert_eq!(
        (m.first_look_episodes, m.first_look_count, m.first_look_rate),
        (2, 2, Some(1.0))
    );

    let table = eval::table_i_markdown(&[("m".to_string(), &m)]);
    assert!(
        table.contains("| m | 50.0 % (1/2) | 9.00 (11.90) | 50.0 % (1/2) | 100.0 % (2/2) |"),
        "{table}"
    );
    assert!(table.contains("Human gaze at t*: 100.0 % (1/1)"), "{table}");
}
