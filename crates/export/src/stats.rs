//! Exact statistics for the exports: [`ExactStats`] for numeric features of any type (f64
//! values, so int64 indices and float64 clock times keep every bit), and [`PixelStats`] for
//! camera frames, per channel in [0, 1], from 256-bin histograms of the uint8 pixels (exact:
//! every pixel of every frame, no sampling, constant memory).
//!
//! Both follow numpy as `gazeline_base::stats` does (population std, `linear` quantiles with numpy's
//! two-sided lerp), so a float32 feature gets the same numbers here as in `dataset.json`.

use gazeline_base::stats::neumaier_sum;
use gazeline_base::stats::{FeatureStats, QUANTILE_LEVELS};

/// All values of a `dim`-dimensional feature, for exact mean, std, min, max and quantiles.
#[derive(Debug, Clone)]
pub struct ExactStats {
    columns: Vec<Vec<f64>>,
    count: u64,
}

impl ExactStats {
    pub fn new(dim: usize) -> ExactStats {
        ExactStats {
            columns: vec![Vec::new(); dim],
            count: 0,
        }
    }

    /// Add one vector; `Err(dimension)` names the first NaN/infinity (nothing is added then).
    /// A wrong length is a bug of the caller, not of a file.
    pub fn push(&mut self, row: &[f64]) -> Result<(), usize> {
        debug_assert_eq!(row.len(), self.columns.len());
        if let Some(d) = row.iter().position(|v| !v.is_finite()) {
            return Err(d);
        }
        for (column, &v) in self.columns.iter_mut().zip(row) {
            column.push(v);
        }
        self.count += 1;
        Ok(())
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Dimensions of the feature.
    pub fn dim(&self) -> usize {
        self.columns.len()
    }

    /// Append everything `other` holds (per-episode values into the dataset's).
    pub fn absorb(&mut self, other: &ExactStats) {
        for (mine, theirs) in self.columns.iter_mut().zip(&other.columns) {
            mine.extend_from_slice(theirs);
        }
        self.count += other.count;
    }

    /// The statistics, or `None` when nothing was pushed.
    pub fn finish(&self) -> Option<FeatureStats> {
        if self.count == 0 {
            return None;
        }
        let mut stats = empty_stats(self.count, self.columns.len());
        for column in &self.columns {
            let mut sorted = column.clone();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len() as f64;
            let mean = neumaier_sum(sorted.iter().copied()) / n;
            let variance = neumaier_sum(sorted.iter().map(|x| (x - mean) * (x - mean))) / n;
            let q = QUANTILE_LEVELS.map(|q| gazeline_base::stats::quantile_sorted(&sorted, q));
            push_dimension(
                &mut stats,
                [mean, variance.sqrt(), sorted[0], sorted[sorted.len() - 1]],
                q,
            );
        }
        Some(stats)
    }
}

/// Per-channel histograms of RGB8 pixels over whole frames.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelStats {
    hist: Box<[[u64; 256]; 3]>,
    frames: u64,
}

impl Default for PixelStats {
    fn default() -> Self {
        PixelStats {
            hist: Box::new([[0; 256]; 3]),
            frames: 0,
        }
    }
}

impl PixelStats {
    /// Add one frame of interleaved RGB8 pixels (`len % 3 == 0`).
    pub fn push_rgb8(&mut self, pixels: &[u8]) {
        for px in pixels.chunks_exact(3) {
            self.hist[0][px[0] as usize] += 1;
            self.hist[1][px[1] as usize] += 1;
            self.hist[2][px[2] as usize] += 1;
        }
        self.frames += 1;
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The per-channel histograms (R, G, B; count of each value 0..=255).
    pub fn histograms(&self) -> &[[u64; 256]; 3] {
        &self.hist
    }

    /// Statistics from saved histograms and their frame count (a shard export's record): the
    /// same numbers as pushing those frames again.
    pub fn from_histograms(hist: [[u64; 256]; 3], frames: u64) -> PixelStats {
        PixelStats {
            hist: Box::new(hist),
            frames,
        }
    }

    pub fn absorb(&mut self, other: &PixelStats) {
        for (mine, theirs) in self.hist.iter_mut().zip(other.hist.iter()) {
            for (a, b) in mine.iter_mut().zip(theirs) {
                *a += b;
            }
        }
        self.frames += other.frames;
    }

    /// Statistics per channel (dimension 3) of `pixel / 255`, as numpy would compute them
    /// over all pixels of all frames; `count` is the number of frames (as in LeRobot).
    pub fn finish(&self) -> Option<FeatureStats> {
        if self.frames == 0 {
            return None;
        }
        let mut stats = empty_stats(self.frames, 3);
        for hist in self.hist.iter() {
            let n: u64 = hist.iter().sum();
            if n == 0 {
                return None;
            }
            let s1: u128 = hist
                .iter()
                .enumerate()
                .map(|(v, &c)| v as u128 * c as u128)
                .sum();
            let s2: u128 = hist
                .iter()
                .enumerate()
                .map(|(v, &c)| (v * v) as u128 * c as u128)
                .sum();
            let n128 = n as u128;
            // Exact integer variance numerator: n * sum(x^2) - sum(x)^2 >= 0.
            let var_num = n128 * s2 - s1 * s1;
            let mean = s1 as f64 / n as f64 / 255.0;
            let std = (var_num as f64 / (n as f64 * n as f64)).sqrt() / 255.0;
            let min = hist.iter().position(|&c| c > 0).unwrap_or(0) as f64 / 255.0;
            let max = hist.iter().rposition(|&c| c > 0).unwrap_or(0) as f64 / 255.0;
            let q = QUANTILE_LEVELS.map(|q| hist_quantile(hist, n, q));
            push_dimension(&mut stats, [mean, std, min, max], q);
        }
        Some(stats)
    }
}

/// numpy's linear quantile of `value / 255` over the multiset a histogram describes.
fn hist_quantile(hist: &[u64; 256], n: u64, q: f64) -> f64 {
    let virtual_index = (n - 1) as f64 * q;
    let below = virtual_index.floor();
    let gamma = virtual_index - below;
    let lo = below as u64;
    let hi = (lo + 1).min(n - 1);
    let a = f64::from(sorted_value(hist, lo)) / 255.0;
    let b = f64::from(sorted_value(hist, hi)) / 255.0;
    // The same two-sided lerp as `gazeline_base::stats::quantile_sorted`.
    let diff = b - a;
    if gamma >= 0.5 {
        b - diff * (1.0 - gamma)
    } else {
        a + diff * gamma
    }
}

/// The `k`-th smallest (0-based) value of the histogram.
fn sorted_value(hist: &[u64; 256], k: u64) -> u8 {
    let mut seen = 0u64;
    for (v, &c) in hist.iter().enumerate() {
        seen += c;
        if seen > k {
            return v as u8;
        }
    }
    255
}

fn empty_stats(count: u64, dim: usize) -> FeatureStats {
    let v = || Vec::with_capacity(dim);
    FeatureStats {
        count,
        mean: v(),
        std: v(),
        min: v(),
        max: v(),
        q01: v(),
        q10: v(),
        q50: v(),
        q90: v(),
        q99: v(),
    }
}

fn push_dimension(s: &mut FeatureStats, [mean, std, min, max]: [f64; 4], q: [f64; 5]) {
    s.mean.push(mean);
    s.std.push(std);
    s.min.push(min);
    s.max.push(max);
    s.q01.push(q[0]);
    s.q10.push(q[1]);
    s.q50.push(q[2]);
    s.q90.push(q[3]);
    s.q99.push(q[4]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_features_match_dataset_statistics() {
        let rows: Vec<[f32; 2]> = (0..257)
            .map(|i| [(i as f32 * 0.37).sin(), i as f32 * 1e-3])
            .collect();
        let reference = FeatureStats::from_rows(2, &rows).unwrap().unwrap();
        let mut exact = ExactStats::new(2);
        for r in &rows {
            exact.push(&[f64::from(r[0]), f64::from(r[1])]).unwrap();
        }
        assert_eq!(exact.finish().unwrap(), reference);
    }

    #[test]
    fn pixel_histogram_equals_the_values_themselves() {
        // Two 2-pixel "frames": channel 0 holds 0, 51, 102, 255.
        let mut p = PixelStats::default();
        p.push_rgb8(&[0, 10, 10, 51, 10, 20]);
        p.push_rgb8(&[102, 10, 30, 255, 10, 40]);
        let s = p.finish().unwrap();
        assert_eq!(s.count, 2);
        let values: Vec<[f32; 1]> = [0.0f32, 51.0, 102.0, 255.0]
            .iter()
            .map(|v| [(f64::from(*v) / 255.0) as f32])
            .collect();
        let direct = FeatureStats::from_rows(1, &values).unwrap().unwrap();
        assert!((s.mean[0] - 102.0 / 255.0).abs() < 1e-15);
        assert!((s.std[0] - direct.std[0]).abs() < 1e-6);
        assert_eq!((s.min[0], s.max[0]), (0.0, 1.0));
        // Median of 0, 51, 102, 255 = 76.5 / 255.
        assert!((s.q50[0] - 76.5 / 255.0).abs() < 1e-15);
        // Channel 1 is constant 10.
        assert_eq!(s.std[1], 0.0);
        assert_eq!(s.q99[1], 10.0 / 255.0);
    }
}
