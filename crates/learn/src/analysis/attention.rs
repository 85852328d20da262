//! The paper's appendix: the sequential attention map M and the subtask-averaged attention S
//! (`docs/analysis.md`; A is one encoder layer's head-averaged attention, `docs/model.md`).

use serde::Serialize;

/// `M[i][j] = A[i][j] / max_j A[i][j]` (rows of zeros stay zero).
pub fn sequential_map(a: &[Vec<f32>]) -> Vec<Vec<f32>> {
    a.iter()
        .map(|row| {
            let m = row.iter().copied().fold(0f32, f32::max);
            if m > 0.0 {
                row.iter().map(|v| v / m).collect()
            } else {
                row.clone()
            }
        })
        .collect()
}

/// For each target step, the source step it attends to most (first on ties).
pub fn most_attended(m: &[Vec<f32>]) -> Vec<usize> {
    m.iter()
        .map(|row| gazeline_nn::mdn::argmax(row.iter().map(|&v| f64::from(v))))
        .collect()
}

/// The four segments' frame ranges from subtask starts (`starts[k]` = first frame of subtask
/// k, in order), the last one running to `len`.
pub fn segments(starts: &[usize], len: usize) -> Vec<std::ops::Range<usize>> {
    (0..starts.len())
        .map(|k| {
            let end = starts.get(k + 1).copied().unwrap_or(len).min(len);
            starts[k].min(end)..end
        })
        .collect()
}

/// `S[target][source]` = mean of `M[i][j]` over i in the target segment and j in the source
/// segment (zeros above the diagonal included); `None` where a segment is empty.
pub fn subtask_average(m: &[Vec<f32>], segs: &[std::ops::Range<usize>]) -> Vec<Vec<Option<f64>>> {
    segs.iter()
        .map(|ti| {
            segs.iter()
                .map(|sj| {
                    if ti.is_empty() || sj.is_empty() {
                        return None;
                    }
                    let mut sum = 0f64;
                    for i in ti.clone() {
                        for j in sj.clone() {
                            sum += m.get(i).and_then(|r| r.get(j)).copied().unwrap_or(0.0) as f64;
                        }
                    }
                    Some(sum / (ti.len() * sj.len()) as f64)
                })
                .collect()
        })
        .collect()
}

/// The dataset-level S: per cell, the mean over the episodes where both segments are
/// non-empty, with how many episodes each cell averages.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SubtaskAttention {
    pub subtasks: Vec<String>,
    /// `values[target][source]`.
    pub values: Vec<Vec<Option<f64>>>,
    pub episodes: Vec<Vec<usize>>,
}

pub fn mean_subtask_attention(
    names: &[String],
    per_episode: &[Vec<Vec<Option<f64>>>],
) -> SubtaskAttention {
    let k = names.len();
    let mut sum = vec![vec![0f64; k]; k];
    let mut n = vec![vec![0usize; k]; k];
    for s in per_episode {
        for (t, row) in s.iter().enumerate().take(k) {
            for (j, v) in row.iter().enumerate().take(k) {
                if let Some(v) = v {
                    sum[t][j] += v;
                    n[t][j] += 1;
                }
            }
        }
    }
    SubtaskAttention {
        subtasks: names.to_vec(),
        values: (0..k)
            .map(|t| {
                (0..k)
                    .map(|j| (n[t][j] > 0).then(|| sum[t][j] / n[t][j] as f64))
                    .collect()
            })
            .collect(),
        episodes: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_follow_the_appendix_formulas() {
        // A 4-step causal attention, rows sum to 1.
        let a = vec![
            vec![1.0, 0.0, 0.0, 0.0],
            vec![0.25, 0.75, 0.0, 0.0],
            vec![0.5, 0.25, 0.25, 0.0],
            vec![0.1, 0.2, 0.3, 0.4],
        ];
        let m = sequential_map(&a);
        assert_eq!(m[1], vec![1.0 / 3.0, 1.0, 0.0, 0.0]);
        assert_eq!(m[2], vec![1.0, 0.5, 0.5, 0.0]);
        assert_eq!(most_attended(&m), vec![0, 1, 0, 3]);
        // Two segments: [0, 2) and [2, 4).
        let segs = segments(&[0, 2], 4);
        assert_eq!(segs, vec![0..2, 2..4]);
        let s = subtask_average(&m, &segs);
        // Target 0 over source 1: rows 0-1, cols 2-3: all zeros (above the diagonal).
        assert_eq!(s[0][1], Some(0.0));
        // Target 1 over source 0: rows 2-3, cols 0-1: (1 + 0.5 + 0.25 + 0.5) / 4.
        let want = (1.0 + 0.5 + 0.1 / 0.4 + 0.2 / 0.4) / 4.0;
        assert!((s[1][0].unwrap() - want).abs() < 1e-6);
        // An empty segment gives no value, and the dataset mean skips it.
        let s2 = subtask_average(&m, &segments(&[0, 4], 4));
        assert_eq!(s2[1][1], None);
        let mean = mean_subtask_attention(&["a".into(), "b".into()], &[s.clone(), s2]);
        assert_eq!(mean.episodes[1][1], 1);
        assert_eq!(mean.values[1][1], s[1][1]);
        assert_eq!(mean.episodes[0][0], 2);
    }
}
