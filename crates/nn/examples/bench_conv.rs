//! Rust side of the convolution benchmark (see crates/nn/benches/conv/bench_conv.py, which runs
//! this and the PyTorch side on the same shapes and prints the ratios).
//!
//! Usage: bench_conv [--impl fast|candle] [--batch N] [--reps R] [--what encoder|layers|all]
//!
//! Prints one JSON object a line: {"impl", "what", "fwd_s", "fwdbwd_s"} with the median of
//! R timed runs after one warm-up. The loss for forward+backward is `sum(output)`, the same
//! as the PyTorch side. Forward is timed on tensors without variables (inference).

use candle_core::{Device, Result, Tensor, Var};
use gazeline_nn::conv::{conv2d_k3, conv2d_k3_relu};
use std::time::Instant;

/// (c_in, c_out, stride, input side, relu) of the gaze encoder.
const ENCODER: [(usize, usize, usize, usize, bool); 5] = [
    (3, 16, 2, 64, true),
    (16, 32, 1, 32, true),
    (32, 32, 2, 32, true),
    (32, 32, 1, 16, true),
    (32, 16, 1, 16, false),
];

#[derive(Clone, Copy, PartialEq)]
enum Impl {
    Fast,
    Candle,
}

fn layer(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    relu: bool,
    imp: Impl,
) -> Result<Tensor> {
    match imp {
        Impl::Fast => {
            if relu {
                conv2d_k3_relu(x, w, Some(b), stride)
            } else {
                conv2d_k3(x, w, Some(b), stride)
            }
        }
        Impl::Candle => {
            let y = x
                .conv2d(w, 1, stride, 1, 1)?
                .broadcast_add(&b.reshape((1, (), 1, 1))?)?;
            if relu {
                y.relu()
            } else {
                Ok(y)
            }
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn time<F: FnMut() -> Result<()>>(reps: usize, mut f: F) -> Result<f64> {
    f()?; // warm-up
    let mut ts = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        ts.push(t.elapsed().as_secs_f64());
    }
    Ok(median(ts))
}

struct Params {
    w: Vec<Var>,
    b: Vec<Var>,
}

fn params(dev: &Device) -> Result<Params> {
    let (mut w, mut b) = (vec![], vec![]);
    for &(ci, co, _, _, _) in ENCODER.iter() {
        let bound = 1.0 / ((ci * 9) as f32).sqrt();
        w.push(Var::rand(-bound, bound, (co, ci, 3, 3), dev)?);
        b.push(Var::rand(-bound, bound, co, dev)?);
    }
    Ok(Params { w, b })
}

fn encoder(x: &Tensor, p: &Params, imp: Impl, detach: bool) -> Result<Tensor> {
    let mut h = x.clone();
    for (i, &(_, _, s, _, relu)) in ENCODER.iter().enumerate() {
        let (w, b) = if detach {
            (p.w[i].as_tensor().detach(), p.b[i].as_tensor().detach())
        } else {
            (p.w[i].as_tensor().clone(), p.b[i].as_tensor().clone())
        };
        h = layer(&h, &w, &b, s, relu, imp)?;
    }
    Ok(h)
}

static FAST_SOFTMAX: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(true);

/// Spatial softmax over each channel's H*W positions and the expected (x, y) in [-1, 1]:
/// [n, k, h, w] -> [n, k, 2].
fn spatial_softmax(y: &Tensor) -> Result<Tensor> {
    let (n, k, h, w) = y.dims4()?;
    let flat = y.reshape((n * k, h * w))?;
    let p = if FAST_SOFTMAX.load(std::sync::atomic::Ordering::Relaxed) {
        gazeline_nn::softmax::softmax_last_dim(&flat)?
    } else {
        candle_nn::ops::softmax(&flat, candle_core::D::Minus1)?
    };
    let lin = |m: usize| -> Vec<f32> {
        (0..m)
            .map(|i| -1.0 + 2.0 * i as f32 / (m - 1).max(1) as f32)
            .collect()
    };
    let (lx, ly) = (lin(w), lin(h));
    let mut pos = Vec::with_capacity(h * w * 2);
    for &yv in &ly {
        for &xv in &lx {
            pos.push(xv);
            pos.push(yv);
        }
    }
    let pos = Tensor::from_vec(pos, (h * w, 2), y.device())?;
    p.matmul(&pos)?.reshape((n, k, 2))
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let get = |name: &str, default: &str| -> String {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1).cloned())
            .unwrap_or_else(|| default.to_string())
    };
    let imp = match get("--impl", "fast").as_str() {
        "fast" => Impl::Fast,
        "candle" => Impl::Candle,
        o => panic!("unknown --impl {o}"),
    };
    let imp_name = if imp == Impl::Fast { "fast" } else { "candle" };
    // gazeline's differentiable softmax with the fast conv; candle_nn's ops::softmax with
    // candle's conv (or with --candle-softmax).
    FAST_SOFTMAX.store(
        imp == Impl::Fast && !args.iter().any(|a| a == "--candle-softmax"),
        std::sync::atomic::Ordering::Relaxed,
    );
    let batch: usize = get("--batch", "1120").parse().unwrap();
    let reps: usize = get("--reps", "5").parse().unwrap();
    let what = get("--what", "all");
    let dev = Device::Cpu;
    let p = params(&dev)?;
    eprintln!("rayon threads: {}", rayon::current_num_threads());

    if what == "encoder" || what == "all" {
        let x = Tensor::randn(0f32, 1.0, (batch, 3, 64, 64), &dev)?;
        let fwd = time(reps, || {
            let y = encoder(&x, &p, imp, true)?;
            std::hint::black_box(y);
            Ok(())
        })?;
        let fwdbwd = time(reps, || {
            let y = encoder(&x, &p, imp, false)?;
            let g = y.sum_all()?.backward()?;
            std::hint::black_box(g);
            Ok(())
        })?;
        println!(
            "{{\"impl\":\"{imp_name}\",\"what\":\"encoder\",\"batch\":{batch},\"fwd_s\":{fwd:.5},\"fwdbwd_s\":{fwdbwd:.5}}}"
        );
    }
    if what == "step" || what == "all" {
        // The gaze encoder's part of a training step: encoder, spatial softmax (the
        // differentiable `ops::softmax`), expected keypoint positions, loss = their sum.
        let x = Tensor::randn(0f32, 1.0, (batch, 3, 64, 64), &dev)?;
        let fwdbwd = time(reps, || {
            let y = encoder(&x, &p, imp, false)?;
            let k = spatial_softmax(&y)?;
            let g = k.sum_all()?.backward()?;
            std::hint::black_box(g);
            Ok(())
        })?;
        let fwd = time(reps, || {
            let y = encoder(&x, &p, imp, true)?;
            std::hint::black_box(spatial_softmax(&y)?);
            Ok(())
        })?;
        println!(
            "{{\"impl\":\"{imp_name}\",\"what\":\"encoder + spatial softmax\",\"batch\":{batch},\"fwd_s\":{fwd:.5},\"fwdbwd_s\":{fwdbwd:.5}}}"
        );
    }
    if what == "layers" || what == "all" {
        for (i, &(ci, co, s, hw, relu)) in ENCODER.iter().enumerate() {
            let x = Tensor::randn(0f32, 1.0, (batch, ci, hw, hw), &dev)?;
            // The first layer's input (the images) needs no gradient; the others do.
            let xv = Var::from_tensor(&x)?;
            let xin = if i == 0 {
                x.clone()
            } else {
                xv.as_tensor().clone()
            };
            let (w, b) = (p.w[i].as_tensor(), p.b[i].as_tensor());
            let fwd = time(reps, || {
                let y = layer(&x, &w.detach(), &b.detach(), s, relu, imp)?;
                std::hint::black_box(y);
                Ok(())
            })?;
            let fwdbwd = time(reps, || {
                let y = layer(&xin, w, b, s, relu, imp)?;
                let g = y.sum_all()?.backward()?;
                std::hint::black_box(g);
                Ok(())
            })?;
            println!(
                "{{\"impl\":\"{imp_name}\",\"what\":\"L{} {ci}->{co} s{s} {hw}x{hw}{}\",\"batch\":{batch},\"fwd_s\":{fwd:.5},\"fwdbwd_s\":{fwdbwd:.5}}}",
                i + 1,
                if relu { " +relu" } else { "" }
            );
        }
    }
    Ok(())
}
