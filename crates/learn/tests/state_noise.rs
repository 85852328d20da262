//! The noise injected into the policy's demonstrations (`train --state-noise-m`): the TCP
//! position in the state moves by a seeded delta and the action target by minus that delta
//! (the step back to the demonstrated next state); nothing else changes, and the gaze
//! predictor's batches are untouched. And every policy architecture trains.

use std::path::Path;

use candle_core::{Device, Tensor};
use gazeline_base::rng::Rng;
use gazeline_learn::train::batch::{Batch, StateNoise};
use gazeline_learn::train::data::{load_dataset, LoadOptions};
use gazeline_learn::train::{train, TrainOptions};
use gazeline_nn::config::ModelConfig;
use gazeline_nn::{Arch, Net};
use gazeline_pipeline::ingest::{self, IngestOptions};

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn state_noise_moves_the_state_and_corrects_the_action() {
    let tmp = tempfile::tempdir().unwrap();
    let sample_logs = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../sample_logs"));
    ingest::run(
        &[sample_logs.to_path_buf()],
        tmp.path(),
        &IngestOptions::default(),
    )
    .unwrap();
    let eps = load_dataset(
        tmp.path(),
        LoadOptions {
            fovea: true,
            ..Default::default()
        },
        None,
    )
    .unwrap();
    let refs: Vec<_> = eps.iter().collect();
    // Identity normalization: the batch holds raw metres.
    let cfg = ModelConfig::paper(Net::Policy, Arch::Transformer);
    let clean = Batch::new(&refs, &cfg, &Device::Cpu).unwrap();
    let mut rng = Rng::new(11);
    let sigma_m = 0.01;
    let noisy = Batch::with_noise(
        &refs,
        &cfg,
        &Device::Cpu,
        Some(StateNoise {
            sigma_m,
            rng: &mut rng,
        }),
    )
    .unwrap();
    let (s0, s1) = (values(&clean.state), values(&noisy.state));
    let (a0, a1) = (values(&clean.action), values(&noisy.action));
    let frames: usize = eps.iter().map(|e| e.len()).sum();
    let mut deltas = Vec::new();
    for (i, ((s0, s1), (a0, a1))) in s0.iter().zip(&s1).zip(a0.iter().zip(&a1)).enumerate() {
        let (k, row) = (i % 10, i / 10);
        let (ds, da) = (s1 - s0, a1 - a0);
        if k < 3 {
            // The action goes back by what the state moved: s + d + (a - d) = s + a.
            assert!((ds + da).abs() < 1e-6, "dim {k} row {row}: {ds} {da}");
            if ds != 0.0 {
                deltas.push(ds as f64);
            }
        } else {
            assert_eq!((ds, da), (0.0, 0.0), "dim {k} row {row}");
        }
    }
    // Every real frame carries noise (padding stays 0), about N(0, 0.01) per axis.
    assert_eq!(deltas.len(), 3 * frames);
    let n = deltas.len() as f64;
    let mean = deltas.iter().sum::<f64>() / n;
    let sd = (deltas.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(
        mean.abs() < 0.002 && (0.008..0.012).contains(&sd),
        "mean {mean} sd {sd}"
    );
    // The images and gaze are the demonstration's.
    assert_eq!(values(&clean.gaze_input), values(&noisy.gaze_input));

    // The gaze predictor has no state input: its batches ignore the noise.
    let gcfg = ModelConfig::paper(Net::Gaze, Arch::Transformer);
    let g0 = Batch::new(&refs[..1], &gcfg, &Device::Cpu).unwrap();
    let g1 = Batch::with_noise(
        &refs[..1],
        &gcfg,
        &Device::Cpu,
        Some(StateNoise {
            sigma_m,
            rng: &mut rng,
        }),
    )
    .unwrap();
    assert_eq!(values(&g0.state), values(&g1.state));
    assert_eq!(values(&g0.action), values(&g1.action));

    // Every policy architecture trains, with and without the noise.
    for arch in [Arch::Lstm, Arch::Nonseq] {
        let mut o = TrainOptions::new(Net::Policy, arch);
        o.model.conv_channels = vec![8, 8, 8];
        o.model.conv_strides = vec![2, 2, 2];
        o.model.d_model = 16;
        o.batch_size = 3;
        o.epochs = 1;
        o.state_noise_m = if arch == Arch::Lstm { 0.01 } else { 0.0 };
        let dir = tmp.path().join(format!("policy_{}", arch.as_str()));
        let s = train(tmp.path(), &dir, &o).unwrap();
        assert_eq!(s.config.arch, arch);
        assert!(s.metrics.step_loss.iter().all(|l| l.is_finite()));
    }
}
