//! Exact per-dimension statistics of vector features (state, action, gaze), the numbers that
//! `dataset.json` and the exporters' `stats.json` carry and that policies normalise with.
//!
//! Exact means: every value is kept, so the quantiles are true global quantiles (not the
//! per-episode averages or envelopes LeRobot aggregates), and all arithmetic is in f64.
//! Conventions follow numpy's defaults, which LeRobot uses: `std` is the population standard
//! deviation (`ddof = 0`), quantiles use linear interpolation between the sorted values
//! (`method = "linear"`), with numpy's own two-sided `lerp`.
//!
//! The result depends only on the multiset of values, not on the order they were pushed in
//! (sums run over the sorted values), so a dataset merged from shards in any order gets
//! byte-identical statistics.

use serde::{Deserialize, Serialize};

/// The quantile levels computed, in the order of the `q01 … q99` fields.
pub const QUANTILE_LEVELS: [f64; 5] = [0.01, 0.10, 0.50, 0.90, 0.99];

/// Statistics of one feature, one entry per dimension in every vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureStats {
    /// Number of vectors (frames) the statistics are over; the same for every dimension.
    pub count: u64,
    pub mean: Vec<f64>,
    /// Population standard deviation (numpy `std` with `ddof = 0`).
    pub std: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub q01: Vec<f64>,
    pub q10: Vec<f64>,
    pub q50: Vec<f64>,
    pub q90: Vec<f64>,
    pub q99: Vec<f64>,
}

/// A vector that cannot enter the statistics.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsInputError {
    #[error("vector has {found} values, expected {expected}")]
    WrongLength { expected: usize, found: usize },
    #[error("dimension {dimension} is {value}, expected a finite number")]
    NotFinite { dimension: usize, value: f32 },
}

impl FeatureStats {
    /// Statistics over `rows` (each `dim` long); `Ok(None)` when there are no rows.
    pub fn from_rows<I, R>(dim: usize, rows: I) -> Result<Option<FeatureStats>, StatsInputError>
    where
        I: IntoIterator<Item = R>,
        R: AsRef<[f32]>,
    {
        let mut acc = StatsAccumulator::new(dim);
        for row in rows {
            acc.push(row.as_ref())?;
        }
        Ok(acc.finish())
    }

    /// Number of dimensions of the feature.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// All per-dimension vectors with their JSON names, for checks and exporters.
    pub fn vectors(&self) -> [(&'static str, &[f64]); 9] {
        [
            ("mean", &self.mean),
            ("std", &self.std),
            ("min", &self.min),
            ("max", &self.max),
            ("q01", &self.q01),
            ("q10", &self.q10),
            ("q50", &self.q50),
            ("q90", &self.q90),
            ("q99", &self.q99),
        ]
    }
}

/// Collects vectors (all values, per dimension) until [`StatsAccumulator::finish`].
/// Memory is 4 bytes per value: 10-dim state over a million frames is 40 MB.
#[derive(Debug, Clone)]
pub struct StatsAccumulator {
    columns: Vec<Vec<f32>>,
    count: u64,
}

impl StatsAccumulator {
    pub fn new(dim: usize) -> StatsAccumulator {
        StatsAccumulator {
            columns: vec![Vec::new(); dim],
            count: 0,
        }
    }

    pub fn dim(&self) -> usize {
        self.columns.len()
    }

    /// Vectors pushed so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Add one vector; rejects a wrong length or a NaN/infinity (nothing is added then).
    pub fn push(&mut self, row: &[f32]) -> Result<(), StatsInputError> {
        if row.len() != self.columns.len() {
            return Err(StatsInputError::WrongLength {
                expected: self.columns.len(),
                found: row.len(),
            });
        }
        if let Some((dimension, &value)) = row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(StatsInputError::NotFinite { dimension, value });
        }
        for (column, &value) in self.columns.iter_mut().zip(row) {
            column.push(value);
        }
        self.count += 1;
        Ok(())
    }

    /// The statistics, or `None` when nothing was pushed.
    pub fn finish(self) -> Option<FeatureStats> {
        if self.count == 0 {
            return None;
        }
        let dim = self.columns.len();
        let mut stats = FeatureStats {
            count: self.count,
            mean: Vec::with_capacity(dim),
            std: Vec::with_capacity(dim),
            min: Vec::with_capacity(dim),
            max: Vec::with_capacity(dim),
            q01: Vec::with_capacity(dim),
            q10: Vec::with_capacity(dim),
            q50: Vec::with_capacity(dim),
            q90: Vec::with_capacity(dim),
            q99: Vec::with_capacity(dim),
        };
        for mut column in self.columns {
            column.sort_by(f32::total_cmp);
            let sorted: Vec<f64> = column.into_iter().map(f64::from).collect();
            let n = sorted.len() as f64;
            let mean = neumaier_sum(sorted.iter().copied()) / n;
            let variance = neumaier_sum(sorted.iter().map(|x| (x - mean) * (x - mean))) / n;
            stats.mean.push(mean);
            stats.std.push(variance.sqrt());
            // `sorted` is non-empty: count > 0 and every push adds to every column.
            stats.min.push(sorted[0]);
            stats.max.push(sorted[sorted.len() - 1]);
            let [q01, q10, q50, q90, q99] = QUANTILE_LEVELS.map(|q| quantile_sorted(&sorted, q));
            stats.q01.push(q01);
            stats.q10.push(q10);
            stats.q50.push(q50);
            stats.q90.push(q90);
            stats.q99.push(q99);
        }
        Some(stats)
    }
}

/// numpy's `quantile(x, q)` with the default `method="linear"` over already sorted values:
/// virtual index `h = (n - 1) q`, then numpy's `_lerp` between the neighbours (which
/// interpolates from the upper neighbour when the fraction is at least 0.5, so the result
/// matches numpy to the last bit). Returns NaN for an empty slice.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let virtual_index = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let below = virtual_index.floor();
    let gamma = virtual_index - below;
    let lo = (below as usize).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    let (a, b) = (sorted[lo], sorted[hi]);
    let diff = b - a;
    if gamma >= 0.5 {
        b - diff * (1.0 - gamma)
    } else {
        a + diff * gamma
    }
}

/// Compensated (Neumaier) summation: exact to within one rounding for the sums seen here.
pub fn neumaier_sum(values: impl Iterator<Item = f64>) -> f64 {
    let mut sum = 0.0f64;
    let mut compensation = 0.0f64;
    for v in values {
        let t = sum + v;
        if sum.abs() >= v.abs() {
            compensation += (sum - t) + v;
        } else {
            compensation += (v - t) + sum;
        }
        sum = t;
    }
    sum + compensation
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1.0)
    }

    #[test]
    fn one_to_hundred_matches_numpy() {
        // numpy: np.mean = 50.5, np.std = sqrt((100^2 - 1) / 12), np.quantile(..., q)
        // = 1 + 99 q for 1..=100.
        let rows: Vec<[f32; 1]> = (1..=100).map(|i| [i as f32]).collect();
        let s = FeatureStats::from_rows(1, &rows).unwrap().unwrap();
        assert_eq!(s.count, 100);
        assert_eq!(s.mean, vec![50.5]);
        assert!(close(s.std[0], (9999.0f64 / 12.0).sqrt()));
        assert!(close(s.std[0], 28.866_070_047_722_12));
        assert_eq!((s.min[0], s.max[0]), (1.0, 100.0));
        assert!(close(s.q01[0], 1.99));
        assert!(close(s.q10[0], 10.9));
        assert_eq!(s.q50[0], 50.5);
        assert!(close(s.q90[0], 90.1));
        assert!(close(s.q99[0], 99.01));
    }

    #[test]
    fn constant_column_has_zero_std_and_flat_quantiles() {
        let rows = vec![[5.0f32, -2.5]; 7];
        let s = FeatureStats::from_rows(2, &rows).unwrap().unwrap();
        assert_eq!(s.count, 7);
        assert_eq!(s.mean, vec![5.0, -2.5]);
        assert_eq!(s.std, vec![0.0, 0.0]);
        for (_, v) in s.vectors().into_iter().filter(|(name, _)| *name != "std") {
            assert_eq!(v, &[5.0, -2.5]);
        }
    }

    #[test]
    fn odd_count_unsorted_input() {
        // [3, 1, 2]: mean 2, std sqrt(2/3), median 2, q10 = 1 + 0.2, q90 = 2 + 0.8.
        let rows = [[3.0f32], [1.0], [2.0]];
        let s = FeatureStats::from_rows(1, rows).unwrap().unwrap();
        assert_eq!(s.mean, vec![2.0]);
        assert!(close(s.std[0], (2.0f64 / 3.0).sqrt()));
        assert_eq!(s.q50, vec![2.0]);
        assert!(close(s.q01[0], 1.02));
        assert!(close(s.q10[0], 1.2));
        assert!(close(s.q90[0], 2.8));
        assert!(close(s.q99[0], 2.98));
    }

    #[test]
    fn single_value_and_empty() {
        let s = FeatureStats::from_rows(1, [[4.0f32]]).unwrap().unwrap();
        assert_eq!(
            (s.mean[0], s.std[0], s.q01[0], s.q99[0]),
            (4.0, 0.0, 4.0, 4.0)
        );
        assert_eq!(
            FeatureStats::from_rows(3, Vec::<[f32; 3]>::new()).unwrap(),
            None
        );
    }

    #[test]
    fn order_does_not_change_a_bit() {
        let rows: Vec<[f32; 1]> = (0..1000)
            .map(|i| [((i * 7919) % 1000) as f32 * 0.001])
            .collect();
        let mut reversed = rows.clone();
        reversed.reverse();
        assert_eq!(
            FeatureStats::from_rows(1, &rows).unwrap(),
            FeatureStats::from_rows(1, &reversed).unwrap()
        );
    }

    #[test]
    fn bad_rows_are_rejected() {
        let mut acc = StatsAccumulator::new(2);
        assert_eq!(
            acc.push(&[1.0]),
            Err(StatsInputError::WrongLength {
                expected: 2,
                found: 1
            })
        );
        assert_eq!(
            acc.push(&[1.0, f32::NAN]).unwrap_err().to_string(),
            "dimension 1 is NaN, expected a finite number"
        );
        assert_eq!(acc.count(), 0);
        assert_eq!(acc.finish(), None);
    }
}
