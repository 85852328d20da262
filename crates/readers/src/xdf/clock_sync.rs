//! pyxdf's clock synchronisation: a stream's clock offsets split into segments at clock resets,
//! a Huber line fitted per segment by ADMM, and liblsl's extra sample with a garbage last offset
//! dropped. Kept apart from the chunk reader because its numbers must track pyxdf's, not the
//! file format.

use super::{ClockOffset, XdfStream};

/// How pyxdf's `load_xdf` defaults segment a clock and scale its fit; kept so that gazeline's
/// times match pyxdf's on the same file.
const RESET_TIME_STDS: f64 = 5.0;
const RESET_TIME_SECS: f64 = 5.0;
const RESET_VALUE_STDS: f64 = 10.0;
const RESET_VALUE_SECS: f64 = 1.0;
const WINSOR_THRESHOLD: f64 = 1e-4;
const HUBER_ITERATIONS: usize = 1000;

/// One stretch of a stream on one clock, and the line that maps it to the recorder's clock.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ClockSegment {
    /// First and last sample (inclusive).
    pub samples: (usize, usize),
    /// recorder = stream + `offset_s` + `slope` * stream.
    pub offset_s: f64,
    pub slope: f64,
}

/// A stream's time stamps on the recorder's clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Synchronized {
    /// One per kept sample (the first `time_s.len()` samples of the stream).
    pub time_s: Vec<f64>,
    pub segments: Vec<ClockSegment>,
    /// Samples after the footer's `sample_count` dropped with a garbage last clock offset
    /// (liblsl's extra-sample bug, pylsl#67), as pyxdf drops them.
    pub dropped_extra: usize,
    /// Notes (a segment with no samples, offsets that could not be fitted).
    pub notes: Vec<String>,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let n = s.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// pyxdf's glitch test: a difference further than `stds` MADs and `secs` seconds from the median.
fn glitches(diff: &[f64], stds: f64, secs: f64) -> Vec<bool> {
    let m = median(diff);
    let dev: Vec<f64> = diff.iter().map(|d| (d - m).abs()).collect();
    let mad = median(&dev) + f64::EPSILON;
    dev.iter().map(|&d| d / mad > stds && d > secs).collect()
}

/// The last offset looks like liblsl's garbage one: its interval or value far off the rest.
fn last_offset_corrupted(offsets: &[ClockOffset]) -> bool {
    if offsets.len() < 3 {
        return false;
    }
    let times: Vec<f64> = offsets.iter().map(|o| o.time_s).collect();
    let values: Vec<f64> = offsets.iter().map(|o| o.value_s).collect();
    let intervals: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    let median_interval = median(&intervals[..intervals.len() - 1]);
    let last_interval = intervals[intervals.len() - 1].abs();
    let time_ratio = if median_interval > 0.0 {
        last_interval / median_interval
    } else if last_interval > 0.0 {
        f64::INFINITY
    } else {
        1.0
    };
    let head = &values[..values.len() - 1];
    let mv = median(head);
    let mad = median(&head.iter().map(|v| (v - mv).abs()).collect::<Vec<_>>());
    let z = if mad > f64::EPSILON {
        (values[values.len() - 1] - mv).abs() / (1.4826 * mad)
    } else {
        0.0
    };
    time_ratio > 10.0 || z > 10.0
}

/// Robust line `y ≈ a + b x` minimizing the Huber loss (threshold 1 in the scaled units), by
/// ADMM with rho = 1 for a fixed number of iterations: the method and settings pyxdf uses, so
/// the fitted offsets agree with it. `None` when the times do not span a line.
fn huber_line(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = x.len();
    let x0 = x.iter().cloned().fold(f64::INFINITY, f64::min);
    let xs: Vec<f64> = x.iter().map(|v| v - x0).collect();
    // A^T A for A = [1, xs], and its Cholesky factor L = [[l11, 0], [l21, l22]].
    let (s0, s1, s2) = (
        n as f64,
        xs.iter().sum::<f64>(),
        xs.iter().map(|v| v * v).sum::<f64>(),
    );
    let l11 = s0.sqrt();
    let l21 = s1 / l11;
    let l22sq = s2 - l21 * l21;
    if l22sq.is_nan() || l22sq <= 0.0 || !l22sq.is_finite() {
        return None;
    }
    let l22 = l22sq.sqrt();
    let solve = |b0: f64, b1: f64| {
        // L w = b, then L^T p = w.
        let w0 = b0 / l11;
        let w1 = (b1 - l21 * w0) / l22;
        let p1 = w1 / l22;
        let p0 = (w0 - l21 * p1) / l11;
        (p0, p1)
    };
    let aty = (
        y.iter().sum::<f64>(),
        xs.iter().zip(y).map(|(a, b)| a * b).sum::<f64>(),
    );
    let rho = 1.0;
    let mut z = vec![0.0; n];
    let mut u = vec![0.0; n];
    let mut p = (0.0, 0.0);
    for _ in 0..HUBER_ITERATIONS {
        let (mut b0, mut b1) = aty;
        for i in 0..n {
            let r = z[i] - u[i];
            b0 += r;
            b1 += xs[i] * r;
        }
        p = solve(b0, b1);
        for i in 0..n {
            let d = p.0 + p.1 * xs[i] - y[i] + u[i];
            let shrink = if d != 0.0 {
                (1.0 - (1.0 + 1.0 / rho) / d.abs()).max(0.0)
            } else {
                0.0
            };
            z[i] = rho / (1.0 + rho) * d + 1.0 / (1.0 + rho) * shrink * d;
            u[i] = d - z[i];
        }
    }
    Some((p.0 - p.1 * x0, p.1))
}

pub(super) fn synchronize(s: &XdfStream) -> Synchronized {
    let mut out = Synchronized {
        time_s: s.time_s.clone(),
        segments: Vec::new(),
        dropped_extra: 0,
        notes: Vec::new(),
    };
    let mut offsets: &[ClockOffset] = &s.clock_offsets;
    // liblsl's extra sample with a garbage last offset (pylsl#67): both signs are needed.
    if let Some(count) = s.footer_sample_count {
        if out.time_s.len() as u64 > count && last_offset_corrupted(offsets) {
            out.dropped_extra = out.time_s.len() - count as usize;
            out.time_s.truncate(count as usize);
            offsets = &offsets[..offsets.len() - 1];
            out.notes.push(format!(
                "{} samples past the footer's sample_count {count}, with an anomalous last clock offset (liblsl's extra-sample bug): dropped",
                out.dropped_extra
            ));
        }
    }
    let n = out.time_s.len();
    if n == 0 || offsets.is_empty() {
        if n > 0 {
            out.segments.push(ClockSegment {
                samples: (0, n - 1),
                offset_s: 0.0,
                slope: 0.0,
            });
        }
        return out;
    }
    // Clock segments of the offset series: breaks where the collection time goes back, or a
    // time glitch and a value glitch coincide (a restarted machine).
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    if offsets.len() > 1 {
        let td: Vec<f64> = offsets
            .windows(2)
            .map(|w| w[1].time_s - w[0].time_s)
            .collect();
        let vd: Vec<f64> = offsets
            .windows(2)
            .map(|w| w[1].value_s - w[0].value_s)
            .collect();
        let tg = glitches(&td, RESET_TIME_STDS, RESET_TIME_SECS);
        let vg = glitches(&vd, RESET_VALUE_STDS, RESET_VALUE_SECS);
        let mut start = 0;
        for i in 0..td.len() {
            if td[i] < 0.0 || (tg[i] && vg[i]) {
                ranges.push((start, i));
                start = i + 1;
            }
        }
        ranges.push((start, offsets.len() - 1));
    } else {
        ranges.push((0, 0));
    }
    let coefs: Vec<(f64, f64)> = ranges
        .iter()
        .map(|&(a, b)| {
            if a == b {
                return (offsets[a].value_s, 0.0);
            }
            let x: Vec<f64> = offsets[a..=b]
                .iter()
                .map(|o| o.time_s / WINSOR_THRESHOLD)
                .collect();
            let y: Vec<f64> = offsets[a..=b]
                .iter()
                .map(|o| o.value_s / WINSOR_THRESHOLD)
                .collect();
            match huber_line(&x, &y) {
                Some((i, slope)) => (i * WINSOR_THRESHOLD, slope),
                None => {
                    out.notes.push(format!(
                        "clock offsets {a}..{b} all at one time: not used for synchronization"
                    ));
                    (0.0, 0.0)
                }
            }
        })
        .collect();
    let t = &mut out.time_s;
    // Each sample goes with the segment whose last offset time is nearer than the next one's
    // first (the stamps are in recording order); one segment takes every sample.
    let mut start = 0;
    for (k, (&(_, end), &(a, b))) in ranges.iter().zip(&coefs).enumerate() {
        let stop = if end + 1 < offsets.len() {
            let cur = offsets[end].time_s;
            let next = offsets[end + 1].time_s;
            let first_far = t[start..]
                .iter()
                .position(|v| (v - cur).abs() >= (v - next).abs());
            match first_far {
                Some(i) => start + i,
                None => n,
            }
        } else {
            n
        };
        if stop == start {
            out.notes.push(format!(
                "no samples in clock segment {k} (offsets {}..{end})",
                ranges[k].0
            ));
            continue;
        }
        for v in &mut t[start..stop] {
            *v += a + b * *v;
        }
        out.segments.push(ClockSegment {
            samples: (start, stop - 1),
            offset_s: a,
            slope: b,
        });
        start = stop;
    }
    // pyxdf leaves samples after the last segment's stop unmapped only when a segment was
    // empty; none remain here because the last segment runs to the end.
    out
}
