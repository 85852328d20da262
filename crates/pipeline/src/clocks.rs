//! Clock mappings found from the data: the edges of one TTL line logged by two devices.
//!
//! The reference device's edges are already on session time (through its clock map in
//! `session.toml`); the other device's edges are on its own clock. The line is driven with
//! irregular intervals, so the sequence of intervals identifies which edge is which even when
//! one log misses an edge: every pairing of one edge from each side is tried as an anchor, the
//! edges are matched in time order from it, and the anchor that matches the most wins. A least
//! squares line `t_session = offset + (1 + drift) t_device` through the matched pairs is then
//! refined by matching again with it, until the set of pairs stops changing.

use gazeline_base::clock::ClockMap;

/// How one pair of edges fits the estimated mapping.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgePair {
    /// The reference edge (session time) and its line in the reference file.
    pub reference_s: f64,
    pub reference_line: u64,
    /// The other device's edge (device time) and its line.
    pub device_s: f64,
    pub device_line: u64,
    /// `reference_s - mapped(device_s)`.
    pub residual_s: f64,
}

/// The estimated mapping of the other device's clock and how well it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct TtlFit {
    pub clock: ClockMap,
    pub pairs: Vec<EdgePair>,
    /// Edges of each side that have no partner (a missed or spurious edge).
    pub unmatched_reference: Vec<u64>,
    pub unmatched_device: Vec<u64>,
    pub residual_rms_s: f64,
    pub residual_max_s: f64,
}

/// Why no mapping could be found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("{side} has {found} rising edge(s); at least 3 on each side are needed to match pulse trains (drive the line with irregular pulses during the recording)")]
    TooFewEdges { side: &'static str, found: usize },
    #[error("only {matched} of {reference} reference and {device} device edges line up within {tolerance_s} s; the logs do not hold the same pulse train (wrong column, bit or file?)")]
    NoMatch {
        matched: usize,
        reference: usize,
        device: usize,
        tolerance_s: f64,
    },
}

/// Drifts beyond this (ppm) are not clocks but a wrong pairing: 1000 ppm is 3.6 s an hour.
pub const MAX_DRIFT_PPM: f64 = 1000.0;
/// The drift the anchor search allows before the first fit (quartz clocks: 20-100 ppm).
const ANCHOR_DRIFT_PPM: f64 = 200.0;
/// Device edges tried as anchors: the first few (one of them is a true edge unless the log
/// starts with that many spurious ones), so the search stays quadratic, not cubic.
const ANCHOR_EDGES: usize = 16;

/// Match `reference` edges (session time, with lines) to `device` edges (device time, with
/// lines) and fit the device's clock map. `tolerance_s`: how far a matched edge may sit from
/// its partner (the coarser device's sample interval, or more).
pub fn fit_ttl(
    reference: &[(f64, u64)],
    device: &[(f64, u64)],
    tolerance_s: f64,
) -> Result<TtlFit, FitError> {
    for (side, edges) in [("the reference log", reference), ("the device log", device)] {
        if edges.len() < 3 {
            return Err(FitError::TooFewEdges {
                side,
                found: edges.len(),
            });
        }
    }
    let r: Vec<f64> = reference.iter().map(|e| e.0).collect();
    let d: Vec<f64> = device.iter().map(|e| e.0).collect();
    // Anchors: with drift unknown, edges near the anchor match best; the anchor with the most
    // matches under a pure offset (drift 0) starts the refinement (ties: the smaller sum of
    // distances). The span-dependent slack admits drifts up to ANCHOR_DRIFT_PPM far from it.
    let mut best: Option<(Vec<(usize, usize)>, f64)> = None;
    for &ri in &r {
        for &dj in d.iter().take(ANCHOR_EDGES) {
            let map = (ri - dj, 1.0);
            let pairs = match_edges(&r, &d, map, tolerance_s, dj);
            let cost: f64 = pairs
                .iter()
                .map(|&(a, b)| (r[a] - (map.0 + map.1 * d[b])).abs())
                .sum();
            let better = best.as_ref().is_none_or(|(p, c)| {
                pairs.len() > p.len() || (pairs.len() == p.len() && cost < *c)
            });
            if better {
                best = Some((pairs, cost));
            }
        }
    }
    let (mut pairs, _) = best.expect("at least one anchor");
    let mut map = (0.0, 1.0);
    for _ in 0..8 {
        if pairs.len() < 3 {
            break;
        }
        map = least_squares(&pairs, &r, &d);
        let again = match_edges(&r, &d, map, tolerance_s, f64::NAN);
        if again == pairs {
            break;
        }
        pairs = again;
    }
    let drift_ppm = (map.1 - 1.0) * 1e6;
    if pairs.len() < 3 || pairs.len() * 2 < r.len().min(d.len()) || drift_ppm.abs() > MAX_DRIFT_PPM
    {
        return Err(FitError::NoMatch {
            matched: pairs.len(),
            reference: r.len(),
            device: d.len(),
            tolerance_s,
        });
    }
    let clock = ClockMap {
        offset_s: map.0,
        drift_ppm,
    };
    // The edges of each side that no pair uses, by their lines.
    let unmatched = |edges: &[(f64, u64)], used: &mut dyn Iterator<Item = usize>| {
        let mut paired = vec![false; edges.len()];
        used.for_each(|i| paired[i] = true);
        edges
            .iter()
            .zip(paired)
            .filter(|(_, p)| !p)
            .map(|(e, _)| e.1)
            .collect::<Vec<u64>>()
    };
    let unmatched_reference = unmatched(reference, &mut pairs.iter().map(|p| p.0));
    let unmatched_device = unmatched(device, &mut pairs.iter().map(|p| p.1));
    let pairs: Vec<EdgePair> = pairs
        .iter()
        .map(|&(a, b)| EdgePair {
            reference_s: r[a],
            reference_line: reference[a].1,
            device_s: d[b],
            device_line: device[b].1,
            residual_s: r[a] - clock.session_from_device(d[b]),
        })
        .collect();
    let rms = (pairs
        .iter()
        .map(|p| p.residual_s * p.residual_s)
        .sum::<f64>()
        / pairs.len() as f64)
        .sqrt();
    let max = pairs.iter().map(|p| p.residual_s.abs()).fold(0.0, f64::max);
    Ok(TtlFit {
        clock,
        unmatched_reference,
        unmatched_device,
        pairs,
        residual_rms_s: rms,
        residual_max_s: max,
    })
}

/// Pairs (reference index, device index) in time order: each device edge mapped by `map`
/// takes the nearest reference edge within the tolerance, each edge used once. With an
/// `anchor_s` (device time), the tolerance grows with the distance from it by the largest
/// drift allowed.
fn match_edges(
    r: &[f64],
    d: &[f64],
    map: (f64, f64),
    tolerance_s: f64,
    anchor_s: f64,
) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    let mut next_r = 0;
    for (j, &dj) in d.iter().enumerate() {
        let t = map.0 + map.1 * dj;
        let slack = if anchor_s.is_nan() {
            0.0
        } else {
            (dj - anchor_s).abs() * ANCHOR_DRIFT_PPM * 1e-6
        };
        let tol = tolerance_s + slack;
        // The first reference edge not before t - tol, from where the last match left off.
        while next_r < r.len() && r[next_r] < t - tol {
            next_r += 1;
        }
        let mut k = next_r;
        let mut pick: Option<usize> = None;
        while k < r.len() && r[k] <= t + tol {
            if pick.is_none_or(|p| (r[k] - t).abs() < (r[p] - t).abs()) {
                pick = Some(k);
            }
            k += 1;
        }
        if let Some(p) = pick {
            pairs.push((p, j));
            next_r = p + 1;
        }
    }
    pairs
}

/// `r = a + b d` through the pairs, on centred values (device clocks can be ~1e9 s).
fn least_squares(pairs: &[(usize, usize)], r: &[f64], d: &[f64]) -> (f64, f64) {
    let n = pairs.len() as f64;
    let (d0, r0) = (d[pairs[0].1], r[pairs[0].0]);
    let (mut sx, mut sy) = (0.0, 0.0);
    for &(a, b) in pairs {
        sx += d[b] - d0;
        sy += r[a] - r0;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for &(a, b) in pairs {
        let (x, y) = (d[b] - d0 - mx, r[a] - r0 - my);
        sxx += x * x;
        sxy += x * y;
    }
    let b = if sxx > 0.0 { sxy / sxx } else { 1.0 };
    // r - r0 - my = b (d - d0 - mx)  =>  r = (r0 + my - b (d0 + mx)) + b d
    (r0 + my - b * (d0 + mx), b)
}

/// Where a session has no sync line: how the gaze lines up with the hand. People look where
/// the hand is going before it gets there (0.3-1 s in eye-hand studies of pick-and-place; up
/// to a whole reach when the eyes wait on the target, as the synthetic operator's do), so the
/// gaze point and the TCP's image point move together with the gaze ahead: the best shift is
/// negative and within a few seconds. A gaze clock that is off by seconds moves it by as much.
/// Coarse (the lead varies with task, operator and session, by a second or so): it finds
/// offsets of seconds, not milliseconds.
#[derive(Debug, Clone, PartialEq)]
pub struct HandFit {
    /// The shift s at which gaze(t + s) best matches the hand's image point at t (s).
    pub shift_s: f64,
    /// The correlation there (Pearson, mean of x and y), and the best one at least 1 s away.
    pub correlation: f64,
    pub runner_up: f64,
    /// Grid instants that entered the correlation at the best shift.
    pub pairs: usize,
}

/// The shifts a right gaze clock gives (s): the eyes ahead of the hand by up to a few seconds.
pub const PLAUSIBLE_HAND_SHIFT_S: (f64, f64) = (-3.0, 0.1);

/// Cross-correlate `gaze` with `hand` (session time, normalized image point; the gaze's lost
/// samples left out) over shifts within `max_shift_s`, on a `step_s` grid. `None` when fewer
/// than 100 instants overlap at every shift.
pub fn gaze_hand_shift(
    gaze: &[(f64, [f64; 2])],
    hand: &[(f64, [f64; 2])],
    max_shift_s: f64,
    step_s: f64,
) -> Option<HandFit> {
    let (h0, h1) = (hand.first()?.0, hand.last()?.0);
    let n = ((h1 - h0) / step_s).floor() as usize + 1;
    let at = |k: usize| h0 + k as f64 * step_s;
    let h: Vec<Option<[f64; 2]>> = (0..n)
        .map(|k| interpolate(hand, at(k), f64::INFINITY))
        .collect();
    let lags = (max_shift_s / step_s).round() as i64;
    // The gaze on the same grid, extended by the largest shift both ways; a gap of more than
    // two grid steps without a sample is no value.
    let g_at = |k: i64| interpolate(gaze, h0 + k as f64 * step_s, 2.0 * step_s);
    let g: Vec<Option<[f64; 2]>> = (-lags..n as i64 + lags).map(g_at).collect();
    let mut scores = Vec::new();
    for lag in -lags..=lags {
        let pairs: Vec<([f64; 2], [f64; 2])> = (0..n)
            .filter_map(|k| {
                let gi = (k as i64 + lag + lags) as usize;
                Some((g[gi]?, h[k]?))
            })
            .collect();
        if pairs.len() < 100 {
            continue;
        }
        let r = (pearson(&pairs, 0) + pearson(&pairs, 1)) / 2.0;
        if r.is_finite() {
            scores.push((lag as f64 * step_s, r, pairs.len()));
        }
    }
    let best = scores.iter().copied().max_by(|a, b| a.1.total_cmp(&b.1))?;
    let runner_up = scores
        .iter()
        .filter(|s| (s.0 - best.0).abs() >= 1.0)
        .map(|s| s.1)
        .fold(f64::NEG_INFINITY, f64::max);
    Some(HandFit {
        shift_s: best.0,
        correlation: best.1,
        runner_up,
        pairs: best.2,
    })
}

/// The value at `t` by linear interpolation between the samples around it, when they are at
/// most `max_gap_s` apart.
fn interpolate(s: &[(f64, [f64; 2])], t: f64, max_gap_s: f64) -> Option<[f64; 2]> {
    let i = s.partition_point(|p| p.0 < t);
    let b = s.get(i)?;
    if b.0 == t {
        return Some(b.1);
    }
    let a = s.get(i.checked_sub(1)?)?;
    if b.0 - a.0 > max_gap_s {
        return None;
    }
    let w = (t - a.0) / (b.0 - a.0);
    Some([
        a.1[0] + w * (b.1[0] - a.1[0]),
        a.1[1] + w * (b.1[1] - a.1[1]),
    ])
}

fn pearson(pairs: &[([f64; 2], [f64; 2])], axis: usize) -> f64 {
    let n = pairs.len() as f64;
    let (mx, my) = pairs
        .iter()
        .fold((0.0, 0.0), |(x, y), (g, h)| (x + g[axis], y + h[axis]));
    let (mx, my) = (mx / n, my / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (g, h) in pairs {
        let (x, y) = (g[axis] - mx, h[axis] - my);
        sxy += x * y;
        sxx += x * x;
        syy += y * y;
    }
    sxy / (sxx * syy).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Irregular pulses (0.3-2 s apart) of a seeded generator, on the reference's session time.
    fn train(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = gazeline_base::rng::Rng::new(seed);
        let mut t = 0.7;
        (0..n)
            .map(|_| {
                t += rng.uniform(0.3, 2.0);
                t
            })
            .collect()
    }

    fn lines(ts: &[f64]) -> Vec<(f64, u64)> {
        ts.iter()
            .enumerate()
            .map(|(i, &t)| (t, i as u64 + 2))
            .collect()
    }

    #[test]
    fn recovers_offset_and_drift_with_a_missing_edge_and_noise() {
        let truth = ClockMap {
            offset_s: -1234.5678,
            drift_ppm: 37.5,
        };
        let session = train(60, 7);
        let mut rng = gazeline_base::rng::Rng::new(8);
        // The device logs each edge with 50 us of jitter, and misses the 10th.
        let mut device: Vec<f64> = session
            .iter()
            .map(|&s| truth.device_from_session(s) + rng.jitter(5e-5))
            .collect();
        device.remove(9);
        let fit = fit_ttl(&lines(&session), &lines(&device), 0.01).unwrap();
        assert!(
            (fit.clock.offset_s - truth.offset_s).abs() < 1e-3,
            "{fit:?}"
        );
        assert!(
            (fit.clock.drift_ppm - truth.drift_ppm).abs() < 1.0,
            "{fit:?}"
        );
        assert_eq!(fit.pairs.len(), 59);
        assert_eq!(fit.unmatched_reference, vec![11]);
        assert!(fit.unmatched_device.is_empty());
        assert!(fit.residual_max_s < 1e-4);
    }

    #[test]
    fn a_spurious_edge_is_left_unmatched_and_unrelated_trains_do_not_fit() {
        let session = train(30, 3);
        let mut device: Vec<f64> = session.iter().map(|s| s + 100.0).collect();
        device.insert(5, device[4] + 0.05);
        let fit = fit_ttl(&lines(&session), &lines(&device), 0.01).unwrap();
        assert!((fit.clock.offset_s + 100.0).abs() < 1e-9);
        assert_eq!(fit.unmatched_device, vec![7]);
        let other = train(30, 4);
        assert!(matches!(
            fit_ttl(&lines(&session), &lines(&other), 0.01),
            Err(FitError::NoMatch { .. })
        ));
        assert!(matches!(
            fit_ttl(&lines(&session[..2]), &lines(&device), 0.01),
            Err(FitError::TooFewEdges { found: 2, .. })
        ));
    }

    #[test]
    fn the_hand_check_finds_how_far_the_gaze_is_ahead() {
        // The hand wanders smoothly; the gaze shows where it will be 0.7 s later, at 120 Hz
        // with a lost stretch; the robot logs at 125 Hz.
        let path = |t: f64| {
            [
                0.5 + 0.3 * (0.9 * t).sin() * (0.31 * t).cos(),
                0.5 + 0.2 * (1.3 * t).cos(),
            ]
        };
        let hand: Vec<(f64, [f64; 2])> = (0..2500)
            .map(|k| k as f64 * 0.008)
            .map(|t| (t, path(t)))
            .collect();
        let gaze: Vec<(f64, [f64; 2])> = (0..2400)
            .map(|k| k as f64 / 120.0)
            .filter(|t| !(5.0..5.4).contains(t))
            .map(|t| (t, path(t + 0.7)))
            .collect();
        let fit = gaze_hand_shift(&gaze, &hand, 5.0, 0.02).unwrap();
        assert!((fit.shift_s + 0.7).abs() < 0.011, "{fit:?}");
        assert!(
            fit.correlation > 0.99 && fit.runner_up < fit.correlation,
            "{fit:?}"
        );
        assert_eq!(gaze_hand_shift(&gaze[..50], &hand[..50], 5.0, 0.02), None);
    }
}
