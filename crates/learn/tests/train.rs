//! `gazeline train` on the shipped sample sessions: a few steps lower the loss, runs are
//! byte-reproducible from the seed, `--resume` continues exactly, and shards train the same
//! model as the dataset they were exported from.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::Device;
use gazeline_export::{self as export, ExportFormat, ExportOptions};
use gazeline_learn::train::data::{load_dataset, LoadOptions, TrainEpisode};
use gazeline_learn::train::{evaluate, train, TrainOptions};
use gazeline_nn::io::{load, Model};
use gazeline_nn::{Arch, Net};
use gazeline_pipeline::ingest::{self, IngestOptions};

fn sample_logs() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join("sample_logs")
}

/// The sample sessions ingested once for every test here (3 episodes, all in train).
fn dataset() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        ingest::run(&[sample_logs()], dir.path(), &IngestOptions::default()).unwrap();
        dir
    })
    .path()
}

/// A small network so the test steps are quick; the shapes are the paper's kind.
fn small(net: Net, arch: Arch) -> TrainOptions {
    let mut o = TrainOptions::new(net, arch);
    let m = &mut o.model;
    if net == Net::Gaze {
        m.conv_channels = vec![8, 8, 8, 8, 16];
        m.conv_strides = vec![2, 2, 1, 1, 1];
    } else {
        m.conv_channels = vec![8, 8, 8];
        m.conv_strides = vec![2, 2, 2];
    }
    m.d_model = 16;
    m.n_heads = 2;
    m.n_layers = 1;
    m.ff_dim = 32;
    m.mdn_hidden = 32;
    o.batch_size = 2;
    o.learning_rate = 3e-3;
    o.seed = 5;
    o
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn loss_on(model_dir: &Path, eps: &[TrainEpisode]) -> f64 {
    let model = load(model_dir, &Device::Cpu).unwrap();
    let cfg = model.config().clone();
    let refs: Vec<&TrainEpisode> = eps.iter().collect();
    evaluate(&model, &refs, &cfg, &Device::Cpu)
        .unwrap()
        .unwrap()
}

#[test]
fn gaze_training_lowers_the_loss_reproducibly_and_resumes_exactly() {
    let ds = dataset();
    let tmp = tempfile::tempdir().unwrap();
    let eps = load_dataset(
        ds,
        LoadOptions {
            fovea: false,
            ..Default::default()
        },
        None,
    )
    .unwrap();
    assert_eq!(eps.len(), 3);

    let mut init = small(Net::Gaze, Arch::Transformer);
    init.max_steps = Some(0);
    let init_dir = tmp.path().join("init");
    train(ds, &init_dir, &init).unwrap();

    let mut opts = small(Net::Gaze, Arch::Transformer);
    opts.epochs = 4; // 3 episodes, 2 per batch: 2 steps an epoch
    let a = tmp.path().join("a");
    let sa = train(ds, &a, &opts).unwrap();
    assert_eq!(sa.metrics.step_loss.len(), 8);
    assert_eq!(sa.metrics.epochs.len(), 4);
    assert!(sa.metrics.step_loss.iter().all(|l| l.is_finite()));

    // The same episodes score better after 8 steps than at initialisation.
    let before = loss_on(&init_dir, &eps);
    let after = loss_on(&a, &eps);
    assert!(after < before - 0.1, "loss {before:.4} -> {after:.4}");

    // Same seed, same inputs: the same bytes.
    let b = tmp.path().join("b");
    train(ds, &b, &opts).unwrap();
    for f in ["model.safetensors", "config.json", "metrics.json"] {
        assert!(
            read(&a.join(f)) == read(&b.join(f)),
            "{f} differs between two runs"
        );
    }
    // Another seed: other weights.
    let mut other = opts.clone();
    other.seed = 6;
    let c = tmp.path().join("c");
    train(ds, &c, &other).unwrap();
    assert!(read(&a.join("model.safetensors")) != read(&c.join("model.safetensors")));

    // Two epochs, then --resume to four: the uninterrupted run's weights and curves.
    let r = tmp.path().join("r");
    let mut first = opts.clone();
    first.epochs = 2;
    train(ds, &r, &first).unwrap();
    let mut rest = opts.clone();
    rest.resume = true;
    let sr = train(ds, &r, &rest).unwrap();
    assert_eq!(sr.resumed_from_epoch, Some(2));
    assert!(read(&a.join("model.safetensors")) == read(&r.join("model.safetensors")));
    assert!(read(&a.join("metrics.json")) == read(&r.join("metrics.json")));

    // config.json records what a reader needs to trust the model.
    let cfg: serde_json::Value = serde_json::from_slice(&read(&a.join("config.json"))).unwrap();
    assert_eq!(cfg["format"], "gazeline-model/1");
    assert_eq!(cfg["net"], "gaze");
    assert_eq!(cfg["frame_size"], serde_json::json!([256, 256]));
    assert_eq!(cfg["training"]["steps"], 8);
    assert_eq!(cfg["training"]["train_episodes"], 3);
    assert_eq!(
        cfg["normalization"]["state_mean"].as_array().unwrap().len(),
        10
    );
}

#[test]
fn every_arch_and_the_policy_train_on_sample_logs() {
    let ds = dataset();
    let tmp = tempfile::tempdir().unwrap();
    for (net, arch) in [
        (Net::Gaze, Arch::Lstm),
        (Net::Gaze, Arch::Nonseq),
        (Net::Policy, Arch::Transformer),
    ] {
        let mut opts = small(net, arch);
        opts.epochs = 3;
        let dir = tmp.path().join(format!("{net:?}_{}", arch.as_str()));
        let s = train(ds, &dir, &opts).unwrap();
        let l = &s.metrics.step_loss;
        assert_eq!(l.len(), 6);
        let first = (l[0] + l[1]) / 2.0;
        let last = (l[4] + l[5]) / 2.0;
        assert!(
            last < first,
            "{net:?} {}: loss {first:.4} -> {last:.4}",
            arch.as_str()
        );
        let model = load(&dir, &Device::Cpu).unwrap();
        match (net, model) {
            (Net::Policy, Model::Policy(p)) => {
                // Algorithm 1 over a recorded episode: one decision per frame.
                let eps = load_dataset(
                    ds,
                    LoadOptions {
                        fovea: true,
                        ..Default::default()
                    },
                    None,
                )
                .unwrap();
                let ep = &eps[0];
                let b = gazeline_learn::train::batch::Batch::new(&[ep], p.config(), &Device::Cpu)
                    .unwrap();
                let trace = p
                    .execute(
                        &b.images.squeeze(0).unwrap(),
                        &b.gaze_input.squeeze(0).unwrap(),
                        &b.state.squeeze(0).unwrap(),
                    )
                    .unwrap();
                assert_eq!(trace.p.len(), ep.len());
                assert!(trace.excluded.iter().all(|&t| t > 0 && t < ep.len()));
            }
            (Net::Gaze, Model::Gaze(g)) => assert_eq!(g.config().arch, arch),
            _ => panic!("wrong kind of model written"),
        }
    }
}

#[test]
fn shards_train_the_same_model_as_their_dataset() {
    let ds = dataset();
    let tmp = tempfile::tempdir().unwrap();
    let shards = tmp.path().join("shards");
    export::run(ds, &shards, &ExportOptions::new(ExportFormat::Shards)).unwrap();
    for net in [Net::Gaze, Net::Policy] {
        let mut opts = small(net, Arch::Transformer);
        opts.epochs = 1;
        let from_ds = tmp.path().join(format!("{net:?}_ds"));
        let from_shards = tmp.path().join(format!("{net:?}_shards"));
        train(ds, &from_ds, &opts).unwrap();
        train(&shards, &from_shards, &opts).unwrap();
        assert!(
            read(&from_ds.join("model.safetensors"))
                == read(&from_shards.join("model.safetensors")),
            "{net:?}: shards and dataset trained different weights"
        );
    }
}

#[test]
fn training_refuses_what_it_cannot_use() {
    let tmp = tempfile::tempdir().unwrap();
    let err = train(
        tmp.path(),
        &tmp.path().join("m"),
        &small(Net::Gaze, Arch::Transformer),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("neither a dataset") && err.contains("gazeline ingest"),
        "{err}"
    );

    // A checkpoint from another config is not silently continued.
    let ds = dataset();
    let dir = tmp.path().join("m2");
    let mut opts = small(Net::Gaze, Arch::Transformer);
    opts.epochs = 1;
    train(ds, &dir, &opts).unwrap();
    let mut other = opts.clone();
    other.model.d_model = 32;
    other.resume = true;
    let err = train(ds, &dir, &other).unwrap_err().to_string();
    assert!(err.contains("another model config"), "{err}");
}

/// Several inputs train as the union of their episodes: the sample sessions ingested as two
/// datasets (one, then two sessions) train the same weights as all three in one dataset, and
/// an episode in two inputs is refused.
#[test]
fn more_inputs_train_as_their_union() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let s = sample_logs();
    let o = IngestOptions::default();
    ingest::run(&[s.join("replace_s7_0000")], &a, &o).unwrap();
    ingest::run(
        &[s.join("replace_s7_0001"), s.join("replace_s7_0002")],
        &b,
        &o,
    )
    .unwrap();
    let mut opts = small(Net::Policy, Arch::Transformer);
    opts.epochs = 1;
    let whole = tmp.path().join("whole");
    train(dataset(), &whole, &opts).unwrap();
    let mut parts = opts.clone();
    parts.extra_inputs = vec![b.clone()];
    let joined = tmp.path().join("joined");
    let summary = train(&a, &joined, &parts).unwrap();
    let info = summary.config.training.unwrap();
    assert_eq!(info.train_episodes, 3);
    assert!(info.dataset.contains(" + "), "{}", info.dataset);
    assert!(
        read(&whole.join("model.safetensors")) == read(&joined.join("model.safetensors")),
        "two inputs trained other weights than their union"
    );
    parts.extra_inputs = vec![dataset().to_path_buf()];
    let err = train(&a, &tmp.path().join("dup"), &parts)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("replace_s7_0000") && err.contains("distinct"),
        "{err}"
    );
}

/// `policy_gaze`: a policy trains on a gaze model's gaze. Refoveating an episode at its own
/// recorded gaze gives the loader's crops; training with the shipped gaze model records it
/// (folder and weights hash) and learns other weights than the recorded gaze gives; a gaze
/// run with it, or a policy folder as the gaze model, is refused by name.
#[test]
fn a_policy_trains_on_a_gaze_models_gaze() {
    use gazeline_learn::train::data::refoveate;
    let ds = dataset();
    let ids = vec!["replace_s7_0001".to_string()];
    let cropped = load_dataset(
        ds,
        LoadOptions {
            fovea: true,
            encoded: false,
        },
        Some(&ids),
    )
    .unwrap()
    .remove(0);
    let mut stored = load_dataset(
        ds,
        LoadOptions {
            fovea: false,
            encoded: true,
        },
        Some(&ids),
    )
    .unwrap()
    .remove(0);
    let recorded: Vec<[f32; 2]> = cropped
        .gaze_px
        .iter()
        .map(|g| g.unwrap_or([128.0, 128.0]))
        .collect();
    refoveate(&mut stored, &recorded, ds).unwrap();
    let mut compared = 0;
    for (t, g) in cropped.gaze_px.iter().enumerate() {
        if g.is_some() {
            assert_eq!(stored.fovea[t][0], cropped.fovea[t][0], "frame {t}");
            compared += 1;
        }
    }
    assert!(
        compared > stored.len() / 2,
        "{compared} of {}",
        stored.len()
    );
    assert!(refoveate(&mut stored, &recorded[1..], ds).is_err());

    let models = sample_logs().join("models");
    let tmp = tempfile::tempdir().unwrap();
    let mut opts = small(Net::Policy, Arch::Transformer);
    opts.max_steps = Some(2);
    let plain = tmp.path().join("plain");
    train(ds, &plain, &opts).unwrap();
    let mut with_gaze = opts.clone();
    with_gaze.policy_gaze = Some(models.join("gaze_transformer"));
    let predicted = tmp.path().join("predicted");
    let summary = train(ds, &predicted, &with_gaze).unwrap();
    let recorded_as = summary.config.training.unwrap().policy_gaze.unwrap();
    assert!(
        recorded_as.contains("gaze_transformer") && recorded_as.contains("sha256"),
        "{recorded_as}"
    );
    let written = gazeline_nn::ModelConfig::load(&predicted.join("config.json")).unwrap();
    assert_eq!(written.training.unwrap().policy_gaze, Some(recorded_as));
    assert!(
        read(&plain.join("model.safetensors")) != read(&predicted.join("model.safetensors")),
        "the predicted gaze changed nothing"
    );

    let mut gaze_run = small(Net::Gaze, Arch::Transformer);
    gaze_run.policy_gaze = with_gaze.policy_gaze.clone();
    let err = train(ds, &tmp.path().join("g"), &gaze_run)
        .unwrap_err()
        .to_string();
    assert!(err.contains("policy training only"), "{err}");
    let mut wrong = opts.clone();
    wrong.policy_gaze = Some(models.join("policy_transformer"));
    let err = train(ds, &tmp.path().join("w"), &wrong)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("policy_transformer") && err.contains("holds a policy network"),
        "{err}"
    );
}
