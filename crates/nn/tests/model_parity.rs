//! The candle networks against PyTorch: fixtures made by `tests/fixtures/make_parity.py` with
//! `torch.nn` modules (state_dict saved as safetensors as it is) must load unchanged and give
//! PyTorch's outputs to 1e-4; incremental steps must give the full forward's outputs to 1e-5.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use gazeline_nn::io::{load, load_weights, Model};
use gazeline_nn::ModelConfig;

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .join("tests/fixtures/parity")
        .join(name)
}

fn io(name: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture(name).join("io.safetensors"), &Device::Cpu).unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shapes differ");
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn index_list(t: &Tensor) -> Vec<usize> {
    // Stored as floats with a -1 terminator (safetensors needs a non-empty tensor).
    t.to_vec1::<f32>()
        .unwrap()
        .into_iter()
        .filter(|v| *v >= 0.0)
        .map(|v| v as usize)
        .collect()
}

fn gaze_parity(name: &str, layers: usize) {
    let dev = Device::Cpu;
    let Model::Gaze(model) = load(&fixture(name), &dev).unwrap() else {
        panic!("{name} is not a gaze model");
    };
    let io = io(name);
    let out = model.forward(&io["images"], 10000.0, &mut None).unwrap();
    let d = max_diff(&out.mdn, &io["mdn"]);
    assert!(
        d < 1e-4,
        "{name}: MDN parameters differ from PyTorch by {d}"
    );
    assert_eq!(out.attention.len(), layers);
    for (i, a) in out.attention.iter().enumerate() {
        let d = max_diff(a, &io[&format!("attention.{i}")]);
        assert!(d < 1e-4, "{name}: attention of layer {i} differs by {d}");
    }
    let loss = model
        .loss(&out, &io["target"], &io["mask"])
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let want = io["loss"].to_vec1::<f32>().unwrap()[0];
    assert!(
        (loss - want).abs() < 1e-4,
        "{name}: NLL {loss} vs PyTorch {want}"
    );

    // One step at a time with the incremental state equals the full forward.
    let images = &io["images"];
    let l = images.dim(1).unwrap();
    let mut stream = model.start(images.dim(0).unwrap(), images).unwrap();
    for t in 0..l {
        let step_in = images.narrow(1, t, 1).unwrap().squeeze(1).unwrap();
        let (raw, rows) = model.step(&step_in, &mut stream).unwrap();
        let full = out.mdn.narrow(1, t, 1).unwrap().squeeze(1).unwrap();
        let d = max_diff(&raw, &full);
        assert!(
            d < 1e-5,
            "{name}: step {t} differs from the full forward by {d}"
        );
        for (i, row) in rows.iter().enumerate() {
            let full_row = out.attention[i]
                .narrow(1, t, 1)
                .unwrap()
                .squeeze(1)
                .unwrap()
                .narrow(1, 0, t + 1)
                .unwrap();
            let d = max_diff(row, &full_row);
            assert!(
                d < 1e-5,
                "{name}: attention row {t} of layer {i} differs by {d}"
            );
        }
    }
    assert_eq!(stream.position(), l);
}

#[test]
fn gaze_transformer_matches_pytorch() {
    gaze_parity("gaze_transformer", 2);
}

#[test]
fn gaze_lstm_matches_pytorch() {
    gaze_parity("gaze_lstm", 0);
}

#[test]
fn gaze_nonseq_matches_pytorch() {
    gaze_parity("gaze_nonseq", 0);
}

#[test]
fn policy_transformer_matches_pytorch_and_algorithm_1() {
    let dev = Device::Cpu;
    let dir = fixture("policy_transformer");
    let Model::Policy(model) = load(&dir, &dev).unwrap() else {
        panic!("not a policy model");
    };
    let io = io("policy_transformer");
    let out = model
        .forward(&io["crops"], &io["gaze"], &io["state"], 10000.0, &mut None)
        .unwrap();
    for (name, got) in [
        ("action", &out.action),
        ("transition", &out.transition),
        ("hidden", &out.hidden),
    ] {
        let d = max_diff(got, &io[name]);
        assert!(d < 1e-4, "policy {name} differs from PyTorch by {d}");
    }
    for (i, a) in out.attention.iter().enumerate() {
        let d = max_diff(a, &io[&format!("attention.{i}")]);
        assert!(d < 1e-4, "policy attention of layer {i} differs by {d}");
    }

    // Algorithm 1: the incremental run with roll-back excludes exactly the steps that
    // PyTorch's re-run-everything version excludes, at C = 0.9 and at a C where some go.
    let one = |t: &Tensor| t.narrow(0, 0, 1).unwrap().squeeze(0).unwrap();
    let trace = model
        .execute(&one(&io["crops"]), &one(&io["gaze"]), &one(&io["state"]))
        .unwrap();
    assert_eq!(trace.excluded, index_list(&io["excluded"]));
    let c_mid = io["c_mid"].to_vec1::<f32>().unwrap()[0] as f64;
    let mut cfg = ModelConfig::load(&dir.join("config.json")).unwrap();
    cfg.transition_threshold = c_mid;
    let Model::Policy(model) = load_weights(&cfg, &dir.join("model.safetensors"), &dev).unwrap()
    else {
        panic!("not a policy model");
    };
    let trace = model
        .execute(&one(&io["crops"]), &one(&io["gaze"]), &one(&io["state"]))
        .unwrap();
    let want = index_list(&io["excluded_mid"]);
    assert!(!want.is_empty());
    assert_eq!(trace.excluded, want, "C = {c_mid}");
    // Kept steps run at consecutive positions; an excluded step does not advance it.
    let l = trace.p.len();
    let kept: Vec<usize> = (0..l).filter(|t| !want.contains(t)).collect();
    for (pos, t) in kept.iter().enumerate() {
        assert_eq!(trace.position[*t], pos);
    }
}

#[test]
fn loading_rejects_weights_of_another_arch() {
    let dir = fixture("gaze_lstm");
    let mut cfg = ModelConfig::load(&dir.join("config.json")).unwrap();
    cfg.arch = gazeline_nn::Arch::Transformer;
    let err = load_weights(&cfg, &dir.join("model.safetensors"), &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("model.safetensors"), "{err}");
    assert!(
        err.contains("missing") && err.contains("temporal.layers.0.self_attn.in_proj_weight"),
        "{err}"
    );
    assert!(err.contains("temporal.lstm.weight_ih_l0"), "{err}");
}
