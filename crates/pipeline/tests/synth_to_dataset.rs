//! The acceptance run of the ingest issue on 40 synthetic sessions: subtask boundaries against
//! the generator's truth, the exact split, and per-frame gaze against the generator's gaze.

use gazeline_formats::dataset::{self, Split};
use gazeline_formats::frame_table;
use gazeline_pipeline::ingest::{self, IngestOptions};

const SESSIONS: usize = 40;
const SEED: u64 = 2024;

#[test]
fn forty_sessions_match_the_generator() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("sessions");
    gazeline_synth::generate(&src, SESSIONS, SEED).unwrap();
    let out = tmp.path().join("ds");
    let summary = ingest::run(&[src], &out, &IngestOptions::default()).unwrap();
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);
    assert_eq!(summary.episodes.len(), SESSIONS);

    let manifest = dataset::load_manifest(&out).unwrap();
    let n_val = manifest
        .episodes
        .iter()
        .filter(|e| e.split == Some(Split::Val))
        .count();
    assert_eq!((SESSIONS - n_val, n_val), (36, 4), "split sizes");

    let (mut boundaries, mut within_one) = (0usize, 0usize);
    let (mut valid, mut within_2px, mut worst) = (0usize, 0usize, 0.0f64);
    for (index, entry) in manifest.episodes.iter().enumerate() {
        let plan = gazeline_synth::plan_session(SEED, index);
        assert_eq!(plan.session_id(), entry.id);
        let table =
            frame_table::read_episode_with(&out.join(&entry.parquet), frame_table::Images::Skip)
                .unwrap();
        let frames = &table.frames;
        let truth = plan.annotations().ground_truth.unwrap();
        for b in entry.subtasks.iter().skip(1) {
            let t = truth.subtask_start_s[&b.subtask];
            let expected = frames.partition_point(|f| f.t_session_s < t) as i64;
            boundaries += 1;
            if (b.start_frame as i64 - expected).abs() <= 1 {
                within_one += 1;
            }
        }
        // The generator's own samples (session time straight from the generator, not through
        // the files and clock maps), aggregated as the grid defines it: the per-axis median
        // of the valid samples within +-50 ms of the tick.
        let records = plan.gaze_records();
        let (w, h) = (table.meta.width_px as f64, table.meta.height_px as f64);
        for f in frames.iter().filter(|f| !f.gaze_filled) {
            let Some(got) = f.gaze_left_px else { continue };
            let (mut xs, mut ys): (Vec<f64>, Vec<f64>) = records
                .iter()
                .filter(|r| {
                    r.t_session_s >= f.t_session_s - 0.05 && r.t_session_s < f.t_session_s + 0.05
                })
                .filter_map(|r| r.data.map(|d| (d.gaze2d[0] * w, d.gaze2d[1] * h)))
                .unzip();
            assert!(
                !xs.is_empty(),
                "{}: frame {} has gaze but the generator has no sample",
                entry.id,
                f.frame_index
            );
            let want = [median(&mut xs), median(&mut ys)];
            valid += 1;
            let d = ((got[0] as f64 - want[0]).powi(2) + (got[1] as f64 - want[1]).powi(2)).sqrt();
            worst = worst.max(d);
            if d <= 2.0 {
                within_2px += 1;
            }
        }
    }
    let boundary_rate = within_one as f64 / boundaries as f64;
    let gaze_rate = within_2px as f64 / valid as f64;
    eprintln!(
        "boundaries within one frame: {within_one}/{boundaries} ({:.1}%); valid gaze frames within 2 px: {within_2px}/{valid} ({:.1}%), worst {worst:.1} px",
        100.0 * boundary_rate,
        100.0 * gaze_rate
    );
    assert_eq!(boundaries, 3 * SESSIONS, "every episode segmented");
    assert!(boundary_rate >= 0.95, "boundary rate {boundary_rate}");
    assert_eq!(
        within_2px, valid,
        "every valid frame within 2 px (worst {worst:.2} px)"
    );
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
