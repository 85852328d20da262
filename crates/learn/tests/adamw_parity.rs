//! gazeline's AdamW with gradient clipping against `torch.optim.AdamW` after
//! `torch.nn.utils.clip_grad_norm_`: the fixture `tests/fixtures/adamw/` (made by its
//! `make_adamw.py`) holds four tensors, the gradient of each of five steps (three clipped, two
//! not), and PyTorch's parameters and moments after every step.
//!
//! The gradient of `sum(var * G)` is exactly `G`, so each step gets PyTorch's gradient bit for bit
//! and the comparison measures the optimizer alone.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor, Var};
use gazeline_learn::train::optim::AdamW;

fn fixture_dir() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join("tests/fixtures/adamw")
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// Largest |a - b| / (1e-3 + |b|) over the elements: relative, with a floor for values near 0.
fn worst(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.dims(), b.dims());
    values(a)
        .iter()
        .zip(values(b))
        .map(|(x, y)| ((x - y).abs() / (1e-3 + y.abs())) as f64)
        .fold(0.0, f64::max)
}

#[test]
fn adamw_with_clipping_matches_torch_per_tensor_and_step() {
    let dir = fixture_dir();
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let lr = config["lr"].as_f64().unwrap();
    let weight_decay = config["weight_decay"].as_f64().unwrap();
    let max_norm = config["max_norm"].as_f64().unwrap();
    let steps = config["steps"].as_u64().unwrap() as usize;
    // gazeline's optimizer fixes these; the fixture must have been made with them.
    assert_eq!(config["betas"], serde_json::json!([0.9, 0.999]));
    assert_eq!(config["eps"].as_f64(), Some(1e-8));
    let norms: Vec<f64> = config["unclipped_norms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let clipped = norms.iter().filter(|n| **n > max_norm).count();
    assert!(
        clipped >= 2 && clipped < steps,
        "clipping on some steps only: {norms:?}"
    );

    let t: HashMap<String, Tensor> =
        candle_core::safetensors::load(dir.join("adamw_clip.safetensors"), &Device::Cpu).unwrap();
    let mut names: Vec<String> = config["tensors"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    names.sort();
    let vars: Vec<(String, Var)> = names
        .iter()
        .map(|n| {
            (
                n.clone(),
                Var::from_tensor(&t[&format!("init.{n}")]).unwrap(),
            )
        })
        .collect();
    let mut opt = AdamW::new(&vars, lr, weight_decay).unwrap();

    for step in 1..=steps {
        let mut loss = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu).unwrap();
        for (n, var) in &vars {
            let g = &t[&format!("grad.{step}.{n}")];
            loss = (loss + (var.as_tensor() * g).unwrap().sum_all().unwrap()).unwrap();
        }
        let grads = loss.backward().unwrap();
        opt.step(&vars, &grads, max_norm).unwrap();
        assert_eq!(opt.t(), step);
        let state = opt.state();
        for (n, var) in &vars {
            for (ours, theirs) in [
                (var.as_tensor(), format!("param.{step}.{n}")),
                (&state[&format!("m.{n}")], format!("exp_avg.{step}.{n}")),
                (&state[&format!("v.{n}")], format!("exp_avg_sq.{step}.{n}")),
            ] {
                let err = worst(ours, &t[&theirs]);
                // f32 arithmetic in a different order than PyTorch's: a few ulps.
                assert!(
                    err < 2e-5,
                    "step {step} (norm {:.3}, clip {max_norm}): {theirs} differs by {err:.2e}\n ours  {:?}\n torch {:?}",
                    norms[step - 1],
                    values(ours),
                    values(&t[&theirs])
                );
            }
        }
    }
    // The steps moved the parameters well beyond the tolerance (a no-op optimizer fails above).
    let moved = worst(vars[0].1.as_tensor(), &t[&format!("init.{}", names[0])]);
    assert!(moved > 1e-3, "{moved}");
}
