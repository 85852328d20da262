//! Tests against two references (candle's own `conv2d` and one built from differentiable
//! candle primitives) and against finite differences of a direct f64 convolution. Their own
//! file because they are as long as the code they check.

use super::*;
use candle_core::{DType, Device};
use candle_core::{Var, D};

const TOL: f32 = 1e-4;

/// Deterministic pseudo-random values in [-1, 1).
fn rand_vec(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E3779B97F4A7C15).wrapping_add(1);
    (0..len)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn rand_t(shape: &[usize], seed: u64) -> Tensor {
    let len = shape.iter().product();
    Tensor::from_vec(rand_vec(len, seed), shape, &Device::Cpu).unwrap()
}

fn max_rel_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f32::max)
}

/// Reference: candle's own conv2d (+ bias, + relu).
fn reference(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize, relu: bool) -> Tensor {
    let mut y = x.conv2d(w, 1, stride, 1, 1).unwrap();
    if let Some(b) = b {
        y = y.broadcast_add(&b.reshape((1, (), 1, 1)).unwrap()).unwrap();
    }
    if relu {
        y.relu().unwrap()
    } else {
        y
    }
}

/// A second reference from differentiable candle primitives (pad, index_select, matmul):
/// candle 0.11.1's conv2d backward fails on non-square inputs whose height and width
/// need different output paddings at stride > 1 (it derives the padding of both axes
/// from the height), so this one covers those cases too.
fn reference_prims(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    stride: usize,
    relu: bool,
) -> Tensor {
    let (n, c_in, h, wd) = x.dims4().unwrap();
    let c_out = w.dim(0).unwrap();
    let (ho, wo) = ((h - 1) / stride + 1, (wd - 1) / stride + 1);
    let xp = x
        .pad_with_zeros(2, 1, 1)
        .unwrap()
        .pad_with_zeros(3, 1, 1)
        .unwrap();
    let idx = |k: usize, len: usize| {
        let v: Vec<u32> = (0..len).map(|o| (o * stride + k) as u32).collect();
        Tensor::new(v, &Device::Cpu).unwrap()
    };
    let mut patches = vec![];
    for ky in 0..3 {
        for kx in 0..3 {
            let p = xp
                .index_select(&idx(ky, ho), 2)
                .unwrap()
                .index_select(&idx(kx, wo), 3)
                .unwrap();
            patches.push(p);
        }
    }
    // [n, c_in, 9, ho, wo] -> [n, c_in*9, ho*wo]
    let col = Tensor::stack(&patches, 2)
        .unwrap()
        .reshape((n, c_in * 9, ho * wo))
        .unwrap();
    let wm = w.reshape((c_out, c_in * 9)).unwrap();
    let mut y = wm
        .broadcast_matmul(&col)
        .unwrap()
        .reshape((n, c_out, ho, wo))
        .unwrap();
    if let Some(b) = b {
        y = y.broadcast_add(&b.reshape((1, (), 1, 1)).unwrap()).unwrap();
    }
    if relu {
        y.relu().unwrap()
    } else {
        y
    }
}

/// candle's conv2d backward shape bug (see `reference_prims`).
fn candle_bwd_breaks(h: usize, w: usize, stride: usize) -> bool {
    let pad = |d: usize| d - ((((d - 1) / stride + 1) - 1) * stride + 1);
    pad(h) != pad(w)
}

/// A scalar loss with a non-uniform gradient: sum(y * r) for a fixed random r.
fn loss(y: &Tensor, r: &Tensor) -> Tensor {
    (y * r).unwrap().sum_all().unwrap()
}

#[allow(clippy::too_many_arguments)]
fn check_case(
    n: usize,
    c_in: usize,
    c_out: usize,
    h: usize,
    w: usize,
    stride: usize,
    bias: bool,
    relu: bool,
) {
    let seed = (n * 1000 + c_in * 100 + c_out * 10 + h + w * 7 + stride) as u64;
    let x = Var::from_tensor(&rand_t(&[n, c_in, h, w], seed)).unwrap();
    let wt = Var::from_tensor(&rand_t(&[c_out, c_in, 3, 3], seed + 1)).unwrap();
    let b = Var::from_tensor(&rand_t(&[c_out], seed + 2)).unwrap();
    let bias_t = bias.then(|| b.as_tensor());
    let ours = if relu {
        conv2d_k3_relu(&x, &wt, bias_t, stride).unwrap()
    } else {
        conv2d_k3(&x, &wt, bias_t, stride).unwrap()
    };
    let ctx =
        format!("n={n} c_in={c_in} c_out={c_out} {h}x{w} stride={stride} bias={bias} relu={relu}");
    let r = rand_t(ours.dims(), seed + 3);
    let g_ours = loss(&ours, &r).backward().unwrap();
    let mut vars: Vec<(&str, &Var)> = vec![("input", &x), ("weight", &wt)];
    if bias {
        vars.push(("bias", &b));
    }
    for (which, theirs) in [
        ("candle conv2d", reference(&x, &wt, bias_t, stride, relu)),
        (
            "candle primitives",
            reference_prims(&x, &wt, bias_t, stride, relu),
        ),
    ] {
        assert_eq!(ours.dims(), theirs.dims(), "{ctx}");
        let d = max_rel_diff(&ours, &theirs);
        assert!(d <= TOL, "forward differs from {which} by {d} ({ctx})");
        let g_theirs = match loss(&theirs, &r).backward() {
            Ok(g) => g,
            Err(e) => {
                assert!(
                    which == "candle conv2d" && candle_bwd_breaks(h, w, stride),
                    "{which} backward failed: {e} ({ctx})"
                );
                continue;
            }
        };
        for &(name, v) in &vars {
            let a = g_ours
                .get(v)
                .unwrap_or_else(|| panic!("no {name} grad ({ctx})"));
            let e = g_theirs.get(v).unwrap();
            let d = max_rel_diff(a, e);
            assert!(
                d <= TOL,
                "{name} gradient differs from {which} by {d} ({ctx})"
            );
        }
    }
}

#[test]
fn matches_candle_conv2d_values_and_grads() {
    for &stride in &[1, 2, 3] {
        for &(c_in, c_out) in &[(1, 1), (3, 16), (16, 32), (32, 32), (32, 16), (3, 1)] {
            for &n in &[1, 3] {
                for &(h, w) in &[(7, 9), (13, 13), (8, 8), (1, 5), (5, 1), (2, 3), (4, 6)] {
                    check_case(n, c_in, c_out, h, w, stride, true, false);
                }
            }
        }
    }
}

#[test]
fn matches_candle_with_relu_and_without_bias() {
    for &stride in &[1, 2] {
        for &(c_in, c_out) in &[(1, 3), (3, 16), (16, 32)] {
            for &n in &[1, 3] {
                for &(h, w) in &[(7, 9), (13, 13), (16, 15)] {
                    check_case(n, c_in, c_out, h, w, stride, true, true);
                    check_case(n, c_in, c_out, h, w, stride, false, true);
                    check_case(n, c_in, c_out, h, w, stride, false, false);
                }
            }
        }
    }
}

#[test]
fn matches_candle_on_encoder_shapes() {
    // The gaze encoder's five layers at a small batch (input 64x64).
    let layers = [
        (3, 16, 2, 64),
        (16, 32, 1, 32),
        (32, 32, 2, 32),
        (32, 32, 1, 16),
        (32, 16, 1, 16),
    ];
    for (i, &(c_in, c_out, s, hw)) in layers.iter().enumerate() {
        check_case(2, c_in, c_out, hw, hw, s, true, i < 4);
    }
}

/// Finite differences in f64 on the loss sum(y * r), on tiny shapes.
#[test]
fn matches_finite_differences() {
    for &(n, c_in, c_out, h, w, stride, relu) in &[
        (1usize, 1usize, 1usize, 3usize, 4usize, 1usize, false),
        (2, 2, 3, 5, 4, 2, false),
        (1, 3, 2, 5, 5, 1, true),
        (2, 2, 2, 4, 5, 2, true),
    ] {
        let seed = (n + c_in * 3 + h * 5 + stride * 7) as u64;
        let xv = rand_vec(n * c_in * h * w, seed);
        let wv = rand_vec(c_out * c_in * 9, seed + 1);
        let bv = rand_vec(c_out, seed + 2);
        let x = Var::from_vec(xv.clone(), (n, c_in, h, w), &Device::Cpu).unwrap();
        let wt = Var::from_vec(wv.clone(), (c_out, c_in, 3, 3), &Device::Cpu).unwrap();
        let b = Var::from_vec(bv.clone(), c_out, &Device::Cpu).unwrap();
        let y = if relu {
            conv2d_k3_relu(&x, &wt, Some(&b), stride).unwrap()
        } else {
            conv2d_k3(&x, &wt, Some(&b), stride).unwrap()
        };
        let r = rand_t(y.dims(), seed + 3);
        let grads = loss(&y, &r).backward().unwrap();
        let rv = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();

        // The loss in f64 from scratch (a direct convolution).
        let f = |xv: &[f32], wv: &[f32], bv: &[f32]| -> f64 {
            let (ho, wo) = ((h - 1) / stride + 1, (w - 1) / stride + 1);
            let mut l = 0f64;
            for ni in 0..n {
                for co in 0..c_out {
                    for oy in 0..ho {
                        for ox in 0..wo {
                            let mut acc = bv[co] as f64;
                            for ci in 0..c_in {
                                for ky in 0..3 {
                                    for kx in 0..3 {
                                        let iy = (oy * stride + ky) as isize - 1;
                                        let ix = (ox * stride + kx) as isize - 1;
                                        if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize
                                        {
                                            continue;
                                        }
                                        let xi =
                                            ((ni * c_in + ci) * h + iy as usize) * w + ix as usize;
                                        let wi = ((co * c_in + ci) * 3 + ky) * 3 + kx;
                                        acc += xv[xi] as f64 * wv[wi] as f64;
                                    }
                                }
                            }
                            if relu {
                                acc = acc.max(0.0);
                            }
                            l += acc * rv[((ni * c_out + co) * ho + oy) * wo + ox] as f64;
                        }
                    }
                }
            }
            l
        };
        // Exact for a piecewise-linear loss unless a ReLU kink lies within eps (the
        // seeds are fixed and no pre-activation is that close to 0).
        let eps = 1e-3f32;
        let check = |name: &str, base: &[f32], which: usize, analytic: &Tensor| {
            let a = analytic.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for i in 0..base.len() {
                let (mut p, mut m) = (base.to_vec(), base.to_vec());
                p[i] += eps;
                m[i] -= eps;
                let (lp, lm) = match which {
                    0 => (f(&p, &wv, &bv), f(&m, &wv, &bv)),
                    1 => (f(&xv, &p, &bv), f(&xv, &m, &bv)),
                    _ => (f(&xv, &wv, &p), f(&xv, &wv, &m)),
                };
                let num = ((lp - lm) / (p[i] as f64 - m[i] as f64)) as f32;
                let d = (num - a[i]).abs() / a[i].abs().max(1.0);
                assert!(
                    d <= TOL,
                    "{name}[{i}]: finite difference {num} vs analytic {} (case n={n} c_in={c_in} c_out={c_out} {h}x{w} s={stride} relu={relu})",
                    a[i]
                );
            }
        };
        check("input", &xv, 0, grads.get(&x).unwrap());
        check("weight", &wv, 1, grads.get(&wt).unwrap());
        check("bias", &bv, 2, grads.get(&b).unwrap());
    }
}

#[test]
fn non_contiguous_inputs_and_broadcast_grad() {
    // Input given as a transposed view; loss = plain sum (its gradient is a broadcast).
    let x0 = Var::from_tensor(&rand_t(&[2, 3, 9, 7], 11)).unwrap();
    let x = x0.transpose(2, 3).unwrap(); // [2, 3, 7, 9], not contiguous
    let wt = Var::from_tensor(&rand_t(&[4, 3, 3, 3], 12)).unwrap();
    let b = Var::from_tensor(&rand_t(&[4], 13)).unwrap();
    let ours = conv2d_k3(&x, &wt, Some(&b), 2).unwrap();
    let theirs = reference(&x, &wt, Some(&b), 2, false);
    assert!(max_rel_diff(&ours, &theirs) <= TOL);
    let go = ours.sum_all().unwrap().backward().unwrap();
    let gt = theirs.sum_all().unwrap().backward().unwrap();
    for v in [&x0, &wt, &b] {
        assert!(max_rel_diff(go.get(v).unwrap(), gt.get(v).unwrap()) <= TOL);
    }
}

#[test]
fn batch_larger_than_threads_matches() {
    // Enough images that the batch is split across workers (and dW partial sums reduced).
    check_case(37, 4, 8, 10, 11, 1, true, true);
    check_case(37, 4, 8, 10, 11, 2, true, false);
}

/// The encoder (3→16→32→32→32→16, strides 2,1,2,1,1, ReLU after the first four) built
/// from `Conv2dK3` layers: every parameter gets a finite, non-zero gradient, and the
/// gradients equal those of the same network on candle's conv2d.
#[test]
fn encoder_every_parameter_gets_a_gradient() {
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let spec = [
        (3, 16, 2),
        (16, 32, 1),
        (32, 32, 2),
        (32, 32, 1),
        (32, 16, 1),
    ];
    let layers: Vec<Conv2dK3> = spec
        .iter()
        .enumerate()
        .map(|(i, &(ci, co, s))| Conv2dK3::new(ci, co, s, vb.pp(format!("conv{i}"))).unwrap())
        .collect();
    let x = rand_t(&[3, 3, 20, 18], 5);
    let run = |fast: bool| -> Tensor {
        let mut h = x.clone();
        for (i, l) in layers.iter().enumerate() {
            let relu = i + 1 < layers.len();
            h = if fast {
                if relu {
                    l.forward_relu(&h).unwrap()
                } else {
                    l.forward(&h).unwrap()
                }
            } else {
                // 20x18 input: candle's own conv2d backward breaks on the 10x9 layer.
                reference_prims(&h, l.weight(), l.bias(), l.stride(), relu)
            };
        }
        h.mean(D::Minus1).unwrap().sqr().unwrap().sum_all().unwrap()
    };
    let lo = run(true);
    let lr = run(false);
    let (lo_v, lr_v) = (
        lo.to_scalar::<f32>().unwrap(),
        lr.to_scalar::<f32>().unwrap(),
    );
    assert!(
        (lo_v - lr_v).abs() <= TOL * lr_v.abs().max(1.0),
        "{lo_v} vs {lr_v}"
    );
    let go = lo.backward().unwrap();
    let gr = lr.backward().unwrap();
    let vars = varmap.all_vars();
    assert_eq!(vars.len(), 10);
    for v in &vars {
        let g = go.get(v).expect("parameter without gradient");
        let n = g
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(
            n.is_finite() && n > 0.0,
            "zero/non-finite gradient for {:?}",
            v.shape()
        );
        assert!(max_rel_diff(g, gr.get(v).unwrap()) <= TOL);
    }
    // PyTorch names.
    let data = varmap.data().lock().unwrap();
    assert!(data.contains_key("conv0.weight") && data.contains_key("conv4.bias"));
    assert_eq!(data["conv1.weight"].dims(), &[32, 16, 3, 3]);
}

/// Documents the candle 0.11.1 conv2d backward bug this module does not have: a 2x3
/// input at stride 2 trains here, and candle's own conv2d fails in `backward`.
#[test]
fn odd_non_square_stride2_where_candle_backward_fails() {
    let x = Var::from_tensor(&rand_t(&[1, 2, 2, 3], 21)).unwrap();
    let w = Var::from_tensor(&rand_t(&[3, 2, 3, 3], 22)).unwrap();
    assert!(conv2d_k3(&x, &w, None, 2)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .is_ok());
    let candle = x
        .conv2d(&w, 1, 2, 1, 1)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward();
    assert!(
        candle.is_err(),
        "candle's conv2d backward works here now: the workaround in the tests can go"
    );
}

#[test]
fn rejects_bad_shapes() {
    let x = rand_t(&[1, 3, 8, 8], 1);
    let w5 = rand_t(&[4, 3, 5, 5], 2);
    assert!(conv2d_k3(&x, &w5, None, 1).is_err());
    let w = rand_t(&[4, 2, 3, 3], 3);
    assert!(conv2d_k3(&x, &w, None, 1).is_err());
    let w = rand_t(&[4, 3, 3, 3], 3);
    assert!(conv2d_k3(&x, &w, None, 0).is_err());
    let b = rand_t(&[5], 4);
    assert!(conv2d_k3(&x, &w, Some(&b), 1).is_err());
}
