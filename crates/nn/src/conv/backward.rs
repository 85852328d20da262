//! The backward pass: one fused pass per image that recomputes the `im2col`, adds
//! `g x col^T` and the row sums of `g` to the worker's dW and db, and, when the input needs a
//! gradient, scatters `W^T x g` into dx by `col2im`. Its own file because it is the other half
//! of the maths, with its own kernels and a fixed-order reduction for reproducibility.

use rayon::prelude::*;

use super::forward::im2col;
use super::{gemm_par, sgemm, valid_cols, Geom};

/// The batch is cut into at most this many chunks for the weight-gradient sums.
const DW_CHUNKS: usize = 16;

multiversion! {
    /// The adjoint of [`im2col`]: dx[ci, iy, ix] += dcol[...] over every window position.
    /// `dx` must be zeroed by the caller.
    fn col2im(g: &Geom, dcol: &[f32], dx: &mut [f32]) {
        let (h, w, wo, s, p) = (g.h, g.w, g.w_out, g.stride, g.p());
        let cols: [(usize, usize); 3] = [valid_cols(g, 0), valid_cols(g, 1), valid_cols(g, 2)];
        for ci in 0..g.c_in {
            let xc = &mut dx[ci * h * w..(ci + 1) * h * w];
            for ky in 0..3 {
                let base = (ci * 9 + ky * 3) * p;
                let rows = &dcol[base..base + 3 * p];
                let (r0, r1, r2) = (&rows[..p], &rows[p..2 * p], &rows[2 * p..]);
                for oy in 0..g.h_out {
                    let iy = oy * s + ky;
                    if iy == 0 || iy > h {
                        continue;
                    }
                    let d0 = &r0[oy * wo..(oy + 1) * wo];
                    let d1 = &r1[oy * wo..(oy + 1) * wo];
                    let d2 = &r2[oy * wo..(oy + 1) * wo];
                    let dst = &mut xc[(iy - 1) * w..iy * w];
                    match s {
                        1 => {
                            for (o, v) in dst[..w - 1].iter_mut().zip(&d0[1..]) {
                                *o += *v;
                            }
                            for (o, v) in dst.iter_mut().zip(d1) {
                                *o += *v;
                            }
                            for (o, v) in dst[1..].iter_mut().zip(&d2[..w - 1]) {
                                *o += *v;
                            }
                        }
                        2 => {
                            for ((pr, a), b) in dst.chunks_exact_mut(2).zip(d1).zip(d2) {
                                pr[0] += *a;
                                pr[1] += *b;
                            }
                            if w % 2 == 1 {
                                dst[w - 1] += d1[wo - 1];
                            }
                            for (ox, v) in d0.iter().enumerate().skip(1) {
                                dst[2 * ox - 1] += *v;
                            }
                        }
                        _ => {
                            for (kx, (d, &(lo, hi))) in [d0, d1, d2].into_iter().zip(cols.iter()).enumerate() {
                                for (ox, v) in d[lo..hi].iter().enumerate() {
                                    dst[(ox + lo) * s + kx - 1] += *v;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

multiversion! {
    /// m = g where the ReLU output r is positive, else 0.
    fn relu_mask(m: &mut [f32], g: &[f32], r: &[f32]) {
        for ((m, &g), &r) in m.iter_mut().zip(g).zip(r) {
            *m = if r > 0.0 { g } else { 0.0 };
        }
    }
}

multiversion! {
    /// acc[c] += sum of row c of `v` (rows of length `p`), with 16 partial sums a row.
    fn add_row_sums(acc: &mut [f32], v: &[f32], p: usize) {
        for (a, row) in acc.iter_mut().zip(v.chunks_exact(p)) {
            let mut part = [0f32; 16];
            let mut it = row.chunks_exact(16);
            for c in &mut it {
                for (s, x) in part.iter_mut().zip(c) {
                    *s += *x;
                }
            }
            let mut t: f32 = it.remainder().iter().sum();
            t += part.iter().sum::<f32>();
            *a += t;
        }
    }
}

/// Per-worker scratch and partial sums for the backward pass.
struct BwdAcc {
    dw: Vec<f32>,
    db: Vec<f32>,
    col: Vec<f32>,
    dcol: Vec<f32>,
    gmask: Vec<f32>,
}

/// Backward of `out = act(conv(x, w) + b)`. `res` is the op's output (needed for the ReLU
/// mask). Returns (dx if `need_dx`, dw, db).
#[allow(clippy::too_many_arguments)]
pub(super) fn conv_backward(
    g: &Geom,
    x: &[f32],
    w: &[f32],
    res: &[f32],
    grad: &[f32],
    relu: bool,
    need_dx: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    let (p, k, c_out) = (g.p(), g.k(), g.c_out);
    let par = gemm_par(g.n);
    let mut dx = if need_dx {
        vec![0f32; g.n * g.in_img()]
    } else {
        Vec::new()
    };
    let new_acc = || BwdAcc {
        dw: vec![0f32; c_out * k],
        db: vec![0f32; c_out],
        col: vec![0f32; k * p],
        dcol: if need_dx {
            vec![0f32; k * p]
        } else {
            Vec::new()
        },
        gmask: if relu {
            vec![0f32; c_out * p]
        } else {
            Vec::new()
        },
    };
    let step = |mut acc: BwdAcc, i: usize, dxi: Option<&mut [f32]>| -> BwdAcc {
        let xi = &x[i * g.in_img()..(i + 1) * g.in_img()];
        let gi_raw = &grad[i * g.out_img()..(i + 1) * g.out_img()];
        let gi: &[f32] = if relu {
            let ri = &res[i * g.out_img()..(i + 1) * g.out_img()];
            relu_mask(&mut acc.gmask, gi_raw, ri);
            &acc.gmask
        } else {
            gi_raw
        };
        add_row_sums(&mut acc.db, gi, p);
        im2col(g, xi, &mut acc.col);
        unsafe {
            // dw[co, kk] += sum_q g[co, q] * col[kk, q]
            sgemm(
                c_out,
                k,
                p,
                acc.dw.as_mut_ptr(),
                (k, 1),
                true,
                gi.as_ptr(),
                (p, 1),
                acc.col.as_ptr(),
                (1, p),
                par,
            );
        }
        if let Some(dxi) = dxi {
            unsafe {
                // dcol[kk, q] = sum_co w[co, kk] * g[co, q]
                sgemm(
                    k,
                    p,
                    c_out,
                    acc.dcol.as_mut_ptr(),
                    (p, 1),
                    false,
                    w.as_ptr(),
                    (1, k),
                    gi.as_ptr(),
                    (p, 1),
                    par,
                );
            }
            // Write before any read: `dx` comes from a zeroed allocation whose pages are not
            // yet mapped; a read-modify-write first touch would fault twice (zero page, then
            // copy-on-write with a TLB shootdown).
            dxi.fill(0.0);
            col2im(g, &acc.dcol, dxi);
        }
        acc
    };
    let reduce = |mut a: BwdAcc, b: BwdAcc| {
        a.dw.iter_mut().zip(&b.dw).for_each(|(x, y)| *x += y);
        a.db.iter_mut().zip(&b.db).for_each(|(x, y)| *x += y);
        a
    };
    // Fixed chunks reduced in chunk order: the float sums of dW and db do not depend on how
    // rayon schedules the work, so training is bit-reproducible (a fold/reduce_with is not).
    let chunk = g.n.div_ceil(DW_CHUNKS).max(1);
    let accs: Vec<BwdAcc> = if need_dx {
        dx.par_chunks_mut(g.in_img() * chunk)
            .enumerate()
            .map(|(c, dxc)| {
                let mut acc = new_acc();
                for (j, dxi) in dxc.chunks_mut(g.in_img()).enumerate() {
                    acc = step(acc, c * chunk + j, Some(dxi));
                }
                acc
            })
            .collect()
    } else {
        (0..g.n.div_ceil(chunk))
            .into_par_iter()
            .map(|c| {
                let mut acc = new_acc();
                for i in c * chunk..((c + 1) * chunk).min(g.n) {
                    acc = step(acc, i, None);
                }
                acc
            })
            .collect()
    };
    let acc = accs.into_iter().reduce(reduce);
    let (dw, db) = match acc {
        Some(a) => (a.dw, a.db),
        None => (vec![0f32; c_out * k], vec![0f32; c_out]),
    };
    (need_dx.then_some(dx), dw, db)
}
