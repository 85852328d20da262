//! Model speed on the CPU: forward time per episode for each gaze architecture at sequence
//! lengths 64, 256 and 1024, the full forward against incremental steps (KV cache / LSTM
//! state), and training steps per second (batch of 8 episodes of 70 steps, forward + backward +
//! AdamW). Default paper sizes (`docs/model.md`), random weights, random images.
//!
//!   cargo bench -p gazeline-learn --bench model_speed
//!   GAZELINE_BENCH_QUICK=1 cargo bench -p gazeline-learn --bench model_speed   # 64 and 256 only
//!
//! The figures go to docs/PERFORMANCE.md by hand.

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use gazeline_learn::train::batch::Batch;
use gazeline_learn::train::init::{seeded_var_builder, Params};
use gazeline_learn::train::optim::AdamW;
use gazeline_nn::io::{build, Model};
use gazeline_nn::{Arch, ModelConfig, Net};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn gaze_model(arch: Arch, params: &Params) -> gazeline_nn::GazePredictor {
    let cfg = ModelConfig::paper(Net::Gaze, arch);
    match build(&cfg, seeded_var_builder(params, 1, &Device::Cpu)).unwrap() {
        Model::Gaze(g) => g,
        Model::Policy(_) => unreachable!(),
    }
}

fn main() {
    let dev = Device::Cpu;
    let quick = std::env::var_os("GAZELINE_BENCH_QUICK").is_some();
    let lengths: &[usize] = if quick { &[64, 256] } else { &[64, 256, 1024] };
    println!("threads: {}", rayon::current_num_threads());
    println!("| arch | L | full forward (s) | incremental, all L steps (s) | incremental per step at the end (ms) |");
    println!("|---|---|---|---|---|");
    for arch in [Arch::Transformer, Arch::Lstm, Arch::Nonseq] {
        let params = Params::default();
        let model = gaze_model(arch, &params);
        for &l in lengths {
            let images = Tensor::rand(0f32, 1f32, (1, l, 2, 3, 64, 64), &dev).unwrap();
            let reps = if l >= 1024 { 2 } else { 3 };
            let full = median(
                (0..reps)
                    .map(|_| {
                        let t = Instant::now();
                        let out = model.forward(&images, 10000.0, &mut None).unwrap();
                        out.mdn
                            .to_dtype(DType::F32)
                            .unwrap()
                            .sum_all()
                            .unwrap()
                            .to_scalar::<f32>()
                            .unwrap();
                        t.elapsed().as_secs_f64()
                    })
                    .collect(),
            );
            let mut stream = model.start(1, &images).unwrap();
            let t = Instant::now();
            let mut last_ms = 0.0;
            for s in 0..l {
                let ts = Instant::now();
                let x = images.narrow(1, s, 1).unwrap().squeeze(1).unwrap();
                let (raw, _) = model.step(&x, &mut stream).unwrap();
                raw.sum_all().unwrap().to_scalar::<f32>().unwrap();
                if s + 1 == l {
                    last_ms = ts.elapsed().as_secs_f64() * 1e3;
                }
            }
            let inc = t.elapsed().as_secs_f64();
            println!(
                "| {} | {l} | {full:.3} | {inc:.3} | {last_ms:.2} |",
                arch.as_str()
            );
        }
    }

    // Training steps per second on one batch shape: 8 episodes x 70 steps.
    println!();
    println!("| net / arch | training steps/s (batch 8 x 70 steps) | s/step |");
    println!("|---|---|---|");
    for (net, arch) in [
        (Net::Gaze, Arch::Transformer),
        (Net::Gaze, Arch::Lstm),
        (Net::Gaze, Arch::Nonseq),
        (Net::Policy, Arch::Transformer),
    ] {
        let cfg = ModelConfig::paper(net, arch);
        let params = Params::default();
        let model = build(&cfg, seeded_var_builder(&params, 1, &dev)).unwrap();
        let vars = params.sorted();
        let mut opt = AdamW::new(&vars, 1e-3, 1e-4).unwrap();
        let (b, l) = (8, 70);
        let batch = Batch {
            images: Tensor::rand(0f32, 1f32, (b, l, 2, 3, 64, 64), &dev).unwrap(),
            gaze_target: Tensor::rand(-0.9f32, 0.9, (b, l, 2), &dev).unwrap(),
            gaze_mask: Tensor::ones((b, l), DType::F32, &dev).unwrap(),
            gaze_input: Tensor::rand(-0.9f32, 0.9, (b, l, 2), &dev).unwrap(),
            state: Tensor::randn(0f32, 1.0, (b, l, 10), &dev).unwrap(),
            action: Tensor::randn(0f32, 1.0, (b, l, 10), &dev).unwrap(),
            action_mask: Tensor::ones((b, l), DType::F32, &dev).unwrap(),
            step_mask: Tensor::ones((b, l - 1), DType::F32, &dev).unwrap(),
        };
        let steps = 4;
        let mut times = Vec::new();
        for _ in 0..steps {
            let t = Instant::now();
            let loss = match &model {
                Model::Gaze(m) => {
                    let out = m.forward(&batch.images, 5000.0, &mut None).unwrap();
                    m.loss(&out, &batch.gaze_target, &batch.gaze_mask).unwrap()
                }
                Model::Policy(m) => {
                    let out = m
                        .forward(
                            &batch.images,
                            &batch.gaze_input,
                            &batch.state,
                            5000.0,
                            &mut None,
                        )
                        .unwrap();
                    let (a, p) = m
                        .loss(&out, &batch.action, &batch.action_mask, &batch.step_mask)
                        .unwrap();
                    (a + p).unwrap()
                }
            };
            let grads = loss.backward().unwrap();
            opt.step(&vars, &grads, 1.0).unwrap();
            times.push(t.elapsed().as_secs_f64());
        }
        let s = median(times);
        println!("| {net:?} / {} | {:.2} | {s:.2} |", arch.as_str(), 1.0 / s);
    }

    // Where a gaze training step goes: the encoder's forward + backward on the step's 1120
    // images alone (the rest is the temporal block, the MDN loss and AdamW).
    let params = Params::default();
    let enc = gazeline_nn::encoder::GlobalEncoder::new(
        &gazeline_nn::encoder::ConvStackConfig::global_default(),
        seeded_var_builder(&params, 1, &dev).pp("encoder"),
    )
    .unwrap();
    let x = Tensor::rand(0f32, 1f32, (1120, 3, 64, 64), &dev).unwrap();
    let enc_s = median(
        (0..3)
            .map(|_| {
                let t = Instant::now();
                let y = enc.forward(&x).unwrap();
                let _ = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    );
    println!();
    println!("encoder forward+backward on the step's 1120 images: {enc_s:.2} s");
}
