//! `gazeline analyze` end to end on the sample sessions: the `.rrd` read back with rerun's own
//! decoder has the entities, blueprint and per-episode counts the analysis promises; each figure
//! is written as PNG and SVG, the PNGs decode and show the report's data (S cell by cell, each
//! row's most-attended frame at M's maximum), the SVGs parse as XML and name what they show;
//! the report's attention is causal.

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "figure_checks.rs"]
mod figure_checks;
use figure_checks::check_figures;

use gazeline_inspect::artifacts::inspect_rrd;
use gazeline_learn::analysis::{self, AnalyzeOptions};
use gazeline_learn::eval::SplitFilter;
use gazeline_learn::train::{train, TrainOptions};
use gazeline_nn::{Arch, Net};
use gazeline_pipeline::ingest::{self, IngestOptions};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn tiny(arch: Arch) -> TrainOptions {
    let mut o = TrainOptions::new(Net::Gaze, arch);
    let m = &mut o.model;
    m.conv_channels = vec![8, 8, 8, 8, 16];
    m.conv_strides = vec![2, 2, 1, 1, 1];
    m.d_model = 16;
    m.n_heads = 2;
    m.n_layers = 2;
    m.ff_dim = 32;
    m.mdn_hidden = 32;
    o.batch_size = 3;
    o.epochs = 2;
    o.seed = 3;
    o
}

#[test]
fn analyze_writes_a_recording_figures_and_a_report() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    ingest::run(
        &[root().join("sample_logs")],
        &ds,
        &IngestOptions::default(),
    )
    .unwrap();
    let model = tmp.path().join("tf");
    let baseline = tmp.path().join("lstm");
    train(&ds, &model, &tiny(Arch::Transformer)).unwrap();
    train(&ds, &baseline, &tiny(Arch::Lstm)).unwrap();

    let rrd = tmp.path().join("out/analysis.rrd");
    let figures = tmp.path().join("out/figures");
    let report_path = tmp.path().join("out/report.json");
    let opts = AnalyzeOptions {
        baselines: vec![baseline.clone()],
        split: SplitFilter::All,
        rrd: Some(rrd.clone()),
        figures: Some(figures.clone()),
        report: Some(report_path.clone()),
        ..AnalyzeOptions::new(model.clone())
    };
    let report = analysis::run(&ds, &opts).unwrap();
    assert_eq!(report.episodes.len(), 3);
    assert_eq!(report.attention_layer, Some(1));
    assert_eq!(report.table_i.len(), 2);
    assert_eq!(report.table_i[0].name, "transformer");
    assert_eq!(report.table_i[1].name, "lstm");
    // Table I's check at the paper's frame, and the two other frames, in all three episodes.
    let m0 = &report.table_i[0].metrics;
    assert_eq!(m0.success_episodes, 3);
    assert_eq!(m0.nearest_episodes, 3);
    assert_eq!(m0.first_look_episodes, 3);
    // The operator looks at the green apple's old plate when the gripper closes on the red apple,
    // in every sample session: a property of synth's operator (the saccade to the destination
    // starts 0.05-0.2 s before the grasp) and of the sync's gaze, not of how t* is chosen.
    assert_eq!((m0.human_success_episodes, m0.human_success_count), (3, 3));
    for ep in &report.episodes {
        let red_place = ep.subtask_starts.as_ref().unwrap()[3];
        for m in &ep.models {
            let grasp = m.success.as_ref().unwrap();
            let nearest = m.nearest.as_ref().unwrap();
            let first = m.first_look.as_ref().unwrap();
            // t* is the grasp: red_place's first frame, where the human is already on the plate,
            // so the human's first look there is t* itself and the nearest frame is not before it.
            assert_eq!(grasp.frame, red_place, "{}", ep.id);
            assert_eq!(
                grasp.human_plate.as_deref(),
                Some(grasp.green_plate.as_str()),
                "{}",
                ep.id
            );
            assert_eq!(first.frame, grasp.frame, "{}", ep.id);
            assert!(grasp.frame <= nearest.frame, "{}", ep.id);
        }
        // Causal attention: no step attends to a later one.
        assert_eq!(ep.most_attended.len(), ep.frames);
        assert!(
            ep.most_attended.iter().enumerate().all(|(i, &j)| j <= i),
            "{}",
            ep.id
        );
        let s = ep.subtask_attention.as_ref().expect("segmented episode");
        assert_eq!(s.len(), 4);
        // Above the diagonal the segments only see zeros (a target cannot see a later source).
        for (t, row) in s.iter().enumerate() {
            for (j, v) in row.iter().enumerate().skip(t + 1) {
                assert_eq!(*v, Some(0.0), "{} S[{t}][{j}]", ep.id);
            }
            assert!(row[t].unwrap() > 0.0);
        }
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report_path).unwrap()).unwrap();
    assert_eq!(json["format"], "gazeline-analysis/1");
    assert_eq!(json["episodes"].as_array().unwrap().len(), 3);

    // The recording, read back with rerun's decoder.
    let info = inspect_rrd(&rrd).unwrap();
    assert!(
        !info.has_log_time,
        "the recording carries a wall-clock log_time"
    );
    assert_eq!(info.recordings.len(), 3);
    assert!(info.blueprints >= 1);
    let eps = gazeline_formats::dataset::load_episode_entries(&ds).unwrap();
    for (rec, ep) in info.recordings.iter().zip(&report.episodes) {
        assert_eq!(rec.application_id, "gazeline_analysis");
        assert_eq!(rec.recording_id, ep.id);
        assert!(rec.blueprint);
        let n = ep.frames as u64;
        assert_eq!(rec.frames, n);
        let rows = |e: &str| {
            rec.entities.get(e).copied().unwrap_or_else(|| {
                panic!("{}: no entity {e}; has {:?}", ep.id, rec.entities.keys())
            })
        };
        for e in [
            "/camera/left",
            "/camera/right",
            "/camera/left/gaze/human",
            "/camera/left/gaze/model",
            "/camera/left/gaze/baseline/lstm",
            "/camera/left/gaze/mixture",
            "/attention/row",
            "/attention/source",
            "/attention/source_info",
            "/subtask",
        ] {
            assert_eq!(rows(e), n, "{} {e}", ep.id);
        }
        for e in [
            "/attention/map",
            "/attention/subtask",
            "/summary/subtask_attention",
            "/summary/table_i",
        ] {
            assert!(rows(e) >= 1, "{} {e}", ep.id);
        }
        let entry = eps.iter().find(|e| e.id == ep.id).unwrap();
        assert_eq!(entry.frames as u64, n);
        let err_rows = rows("/metrics/gaze_error/transformer");
        assert!(err_rows > n / 2 && err_rows <= n + 1, "{err_rows} of {n}");
    }

    // Figures: each as PNG and SVG; the PNGs decode, show the report's data, the SVGs are XML
    // naming what the figure shows.
    check_figures(&figures, &report, "baseline: lstm");

    // inspect reads the recording and the model folders.
    let bin = env!("CARGO_BIN_EXE_gazeline");
    let out = Command::new(bin)
        .args(["inspect"])
        .arg(&rrd)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("3 recording(s)") && text.contains("log_time absent"),
        "{text}"
    );
    let out = Command::new(bin)
        .args(["inspect"])
        .arg(&model)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("net gaze, arch transformer"), "{text}");
    assert!(text.contains("3 train / 0 val episodes"), "{text}");
}

#[test]
fn shipped_models_load_and_record_how_they_were_made() {
    let models = root().join("sample_logs/models");
    for (name, net, arch) in [
        ("gaze_transformer", "gaze", "transformer"),
        ("gaze_lstm", "gaze", "lstm"),
        ("gaze_nonseq", "gaze", "nonseq"),
        ("policy_transformer", "policy", "transformer"),
        ("policy_lstm", "policy", "lstm"),
        ("policy_nonseq", "policy", "nonseq"),
    ] {
        let dir = models.join(name);
        let m = gazeline_inspect::artifacts::inspect_model(&dir)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((m.net.as_str(), m.arch.as_str()), (net, arch));
        let t = m.training.expect("training record");
        // (Global flags such as `-q` may come before the subcommand.)
        let words: Vec<&str> = t.command.split_whitespace().collect();
        assert!(
            words[0] == "gazeline" && words.iter().any(|w| *w == "train"),
            "{}",
            t.command
        );
        // `synth --sessions 300 --seed 2026`, ingested 270 train / 30 val; the policies last on
        // those plus 300 sessions with approach misses (`--seed 2027 --approach-miss-m 0.03`),
        // 540 train / 60 val, on the gaze their own architecture's gaze model predicts.
        let policy = net == "policy";
        let want = if policy { (540, 60) } else { (270, 30) };
        assert_eq!((t.train_episodes, t.val_episodes), want, "{name}");
        match (&t.policy_gaze, policy) {
            (Some(g), true) => assert!(g.contains(&format!("gaze_{arch} ")), "{name}: {g}"),
            (None, false) => {}
            (g, _) => panic!("{name}: policy_gaze {g:?}"),
        }
        assert!(
            m.weights_bytes < 3_000_000,
            "{name}: {} bytes",
            m.weights_bytes
        );
    }
}
