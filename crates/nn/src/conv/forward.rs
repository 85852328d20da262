//! The forward pass: per image, `im2col` into a worker's buffer and one GEMM
//! `out = W x col` written straight into the NCHW output, bias pre-filled and the ReLU fused.
//! Its own file because it is one half of the maths; the backward reuses its `im2col`.

use rayon::prelude::*;

use super::{gemm_par, sgemm, valid_cols, Geom};

multiversion! {
    /// col[(ci*9 + ky*3 + kx) * P + oy*w_out + ox] = x[ci, oy*s + ky - 1, ox*s + kx - 1]
    /// (0 outside the image).
    pub(super) fn im2col(g: &Geom, x: &[f32], col: &mut [f32]) {
        let (h, w, wo, s, p) = (g.h, g.w, g.w_out, g.stride, g.p());
        let cols: [(usize, usize); 3] = [valid_cols(g, 0), valid_cols(g, 1), valid_cols(g, 2)];
        for ci in 0..g.c_in {
            let xc = &x[ci * h * w..(ci + 1) * h * w];
            for ky in 0..3 {
                let base = (ci * 9 + ky * 3) * p;
                let (r0, rest) = col[base..base + 3 * p].split_at_mut(p);
                let (r1, r2) = rest.split_at_mut(p);
                for oy in 0..g.h_out {
                    let d0 = &mut r0[oy * wo..(oy + 1) * wo];
                    let d1 = &mut r1[oy * wo..(oy + 1) * wo];
                    let d2 = &mut r2[oy * wo..(oy + 1) * wo];
                    let iy = oy * s + ky;
                    if iy == 0 || iy > h {
                        d0.fill(0.0);
                        d1.fill(0.0);
                        d2.fill(0.0);
                        continue;
                    }
                    let src = &xc[(iy - 1) * w..iy * w];
                    match s {
                        1 => {
                            // ix = ox + kx - 1: three shifted copies of the row.
                            d0[0] = 0.0;
                            d0[1..].copy_from_slice(&src[..w - 1]);
                            d1.copy_from_slice(src);
                            d2[..w - 1].copy_from_slice(&src[1..]);
                            d2[w - 1] = 0.0;
                        }
                        2 => {
                            // kx = 1 reads the even columns, kx = 2 the odd ones, kx = 0 the
                            // odd ones shifted by one output column.
                            for (ox, pr) in src.chunks_exact(2).enumerate() {
                                d1[ox] = pr[0];
                                d2[ox] = pr[1];
                            }
                            if w % 2 == 1 {
                                d1[wo - 1] = src[w - 1];
                                d2[wo - 1] = 0.0;
                            }
                            d0[0] = 0.0;
                            d0[1..].copy_from_slice(&d2[..wo - 1]);
                        }
                        _ => {
                            for (kx, (d, &(lo, hi))) in
                                [d0, d1, d2].into_iter().zip(cols.iter()).enumerate()
                            {
                                d[..lo].fill(0.0);
                                d[hi..].fill(0.0);
                                for (ox, v) in d[lo..hi].iter_mut().enumerate() {
                                    *v = src[(ox + lo) * s + kx - 1];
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
    /// v = max(v, 0), NaN kept.
    fn relu_inplace(v: &mut [f32]) {
        for x in v.iter_mut() {
            *x = if *x < 0.0 { 0.0 } else { *x };
        }
    }
}

/// One image forward: `out` ([c_out, P]) = W x im2col(x) + b, optionally ReLU'd.
#[allow(clippy::too_many_arguments)]
fn fwd_image(
    g: &Geom,
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    relu: bool,
    col: &mut [f32],
    out: &mut [f32],
    par: gemm::Parallelism,
) {
    let (p, k) = (g.p(), g.k());
    im2col(g, x, col);
    if let Some(b) = b {
        for (o, &bv) in out.chunks_exact_mut(p).zip(b) {
            o.fill(bv);
        }
    }
    // out[co, q] (+)= sum_k w[co, k] * col[k, q]
    unsafe {
        sgemm(
            g.c_out,
            p,
            k,
            out.as_mut_ptr(),
            (p, 1),
            b.is_some(),
            w.as_ptr(),
            (k, 1),
            col.as_ptr(),
            (p, 1),
            par,
        )
    }
    if relu {
        relu_inplace(out);
    }
}

pub(super) fn conv_forward(
    g: &Geom,
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    relu: bool,
) -> Vec<f32> {
    let mut out = vec![0f32; g.n * g.out_img()];
    let par = gemm_par(g.n);
    let col_len = g.k() * g.p();
    out.par_chunks_mut(g.out_img())
        .zip(x.par_chunks(g.in_img()))
        .with_min_len(1)
        .for_each_init(
            || vec![0f32; col_len],
            |col, (o, xi)| fwd_image(g, xi, w, b, relu, col, o, par),
        );
    out
}
