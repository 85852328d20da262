//! Clocks from host receive times: a recorder that stamps every message on arrival (a ROS 2
//! bag's `log_time`) beside the sender's own stamp (`header.stamp`) measures the sender's clock
//! against its own with every message.
//!
//! Arrival is never before sending: `receive = send mapped to the recorder's clock + latency`,
//! latency >= 0 and varying (queues, the network, the scheduler). So the mapping is the line
//! under every (send, receive) point that lies closest to them: of the lines with all points on
//! or above them, the one with the least total latency. That line is an edge of the points'
//! lower convex hull, the one above their mean send time (a linear programme whose optimum is
//! a hull vertex pair; the objective is the line's height at the mean). A minimum-delay
//! estimator of this kind is how network clock sync reads one-way delays; it needs a few
//! messages with the least latency at both ends of the recording, which a few thousand
//! messages give, and it is thrown off by a receive time *before* its send time (a clock that
//! stepped while recording), which the caller should check the latencies for.

use gazeline_base::clock::ClockMap;

/// The recorder's clock against one sender's.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceiveFit {
    /// Recorder time from sender time (both in seconds of their own clocks).
    pub recorder_from_sender: ClockMap,
    pub messages: usize,
    /// Latency above the line (s): median, 99th percentile, largest.
    pub latency_median_s: f64,
    pub latency_p99_s: f64,
    pub latency_max_s: f64,
    /// The first send time (s, sender's clock) and the span the messages cover.
    pub first_sent_s: f64,
    pub span_s: f64,
}

/// An affine map `y = a + k x`, the form every clock map has.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Affine {
    a: f64,
    k: f64,
}

impl Affine {
    fn of(c: &ClockMap) -> Affine {
        Affine {
            a: c.offset_s,
            k: 1.0 + c.drift_ppm * 1e-6,
        }
    }
    fn clock(self) -> ClockMap {
        ClockMap {
            offset_s: self.a,
            drift_ppm: (self.k - 1.0) * 1e6,
        }
    }
    /// `self ∘ inner`.
    fn after(self, inner: Affine) -> Affine {
        Affine {
            a: self.a + self.k * inner.a,
            k: self.k * inner.k,
        }
    }
    fn inverse(self) -> Affine {
        Affine {
            a: -self.a / self.k,
            k: 1.0 / self.k,
        }
    }
}

/// The session clock of a stream whose stamps are on `sender`'s clock, given a reference
/// stream on another sender's clock (`reference_sender`) whose session clock is
/// `reference_session`, and both senders' fits against one recorder:
/// `session ∘ reference⁻¹ ∘ sender`.
pub fn session_clock_via_recorder(
    reference_session: &ClockMap,
    reference_sender: &ClockMap,
    sender: &ClockMap,
) -> ClockMap {
    Affine::of(reference_session)
        .after(Affine::of(reference_sender).inverse())
        .after(Affine::of(sender))
        .clock()
}

/// Fit the recorder's clock against a sender's from `(sent_ns, received_ns)` pairs (any
/// order). `None` with fewer than two distinct send times.
pub fn fit_receive_times(pairs: &[(u64, u64)]) -> Option<ReceiveFit> {
    let (s0, r0) = pairs
        .iter()
        .fold((u64::MAX, u64::MAX), |(s, r), p| (s.min(p.0), r.min(p.1)));
    // Relative seconds keep the hull's arithmetic exact to well under a microsecond.
    let mut pts: Vec<(f64, f64)> = pairs
        .iter()
        .map(|&(s, r)| ((s - s0) as f64 * 1e-9, (r - r0) as f64 * 1e-9))
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let hull = lower_hull(&pts);
    if hull.len() < 2 {
        return None;
    }
    let mean_x = pts.iter().map(|p| p.0).sum::<f64>() / pts.len() as f64;
    let j = hull
        .windows(2)
        .position(|w| w[1].0 >= mean_x)
        .unwrap_or(hull.len() - 2);
    let (p, q) = (hull[j], hull[j + 1]);
    let k = (q.1 - p.1) / (q.0 - p.0);
    let line = |x: f64| p.1 + k * (x - p.0);
    let mut lat: Vec<f64> = pts.iter().map(|&(x, y)| (y - line(x)).max(0.0)).collect();
    lat.sort_by(f64::total_cmp);
    let at = |q: f64| lat[((lat.len() - 1) as f64 * q).round() as usize];
    // recorder = r0 + line(sender - s0), written as offset + k * sender.
    let (s0s, r0s) = (s0 as f64 * 1e-9, r0 as f64 * 1e-9);
    let offset = r0s + (p.1 - k * p.0) - k * s0s;
    Some(ReceiveFit {
        recorder_from_sender: Affine { a: offset, k }.clock(),
        messages: pts.len(),
        latency_median_s: at(0.5),
        latency_p99_s: at(0.99),
        latency_max_s: lat[lat.len() - 1],
        first_sent_s: s0s,
        span_s: pts[pts.len() - 1].0 - pts[0].0,
    })
}

/// Andrew's monotone chain, lower half, of points sorted by x (then y): repeated x keep their
/// lowest point.
fn lower_hull(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut hull: Vec<(f64, f64)> = Vec::new();
    for &p in pts {
        if hull.last().is_some_and(|l| l.0 == p.0) {
            continue; // the same x, higher y: never on the lower hull
        }
        while hull.len() >= 2 {
            let (a, b) = (hull[hull.len() - 2], hull[hull.len() - 1]);
            // Drop b unless a -> b -> p turns left (counter-clockwise).
            if (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0) <= 0.0 {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(p);
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;
    use gazeline_base::rng::Rng;

    /// A sender 2.5 s ahead of the recorder and 40 ppm fast, 60 s at 100 Hz, latencies of
    /// 0.3-3 ms with 5 % spikes to 40 ms: the line is found to 20 us and 0.5 ppm (the least
    /// latencies, near 0.3 ms, are the offset's bias: a constant delay no receive time can
    /// tell from an offset), the latencies read back.
    #[test]
    fn the_line_under_the_receive_times_is_the_clock() {
        let mut rng = Rng::stream(7, "receive");
        let t0_ns: u64 = 1_700_000_000_000_000_000;
        let truth = |sent_s: f64| (sent_s - 2.5) * (1.0 - 40e-6);
        let pairs: Vec<(u64, u64)> = (0..6000)
            .map(|i| {
                let sent = 1_700_000_000.0 + i as f64 * 0.01;
                let mut lat = rng.uniform(0.0003, 0.003);
                if rng.uniform(0.0, 1.0) < 0.05 {
                    lat += rng.uniform(0.0, 0.04);
                }
                let sent_ns = t0_ns + i * 10_000_000;
                let recv_ns = ((truth(sent) + lat) * 1e9).round() as u64;
                (sent_ns, recv_ns)
            })
            .collect();
        let fit = fit_receive_times(&pairs).unwrap();
        let c = fit.recorder_from_sender;
        assert!((c.drift_ppm + 40.0).abs() < 0.5, "{c:?}");
        for sent in [1_700_000_000.0, 1_700_000_030.0, 1_700_000_059.99] {
            let err = c.session_from_device(sent) - (truth(sent) + 0.0003);
            assert!(err.abs() < 20e-6, "{sent}: {err}");
        }
        assert!((fit.latency_median_s - 0.0017).abs() < 3e-4, "{fit:?}");
        assert!(fit.latency_max_s > 0.02 && fit.latency_max_s < 0.045);
        assert_eq!(fit.messages, 6000);
        // Order does not matter; one message is not a line.
        let mut rev = pairs.clone();
        rev.reverse();
        assert_eq!(fit_receive_times(&rev), Some(fit));
        assert_eq!(fit_receive_times(&pairs[..1]), None);
    }

    #[test]
    fn composing_through_the_recorder() {
        // Reference sender: recorder = 10 + 1.00002 t; its session clock: session = -5 + t.
        // Another sender: recorder = 3 + 0.99997 u. Then session(u) = -5 + (3 + 0.99997 u -
        // 10) / 1.00002.
        let r_sess = ClockMap {
            offset_s: -5.0,
            drift_ppm: 0.0,
        };
        let r_rec = ClockMap {
            offset_s: 10.0,
            drift_ppm: 20.0,
        };
        let s_rec = ClockMap {
            offset_s: 3.0,
            drift_ppm: -30.0,
        };
        let c = session_clock_via_recorder(&r_sess, &r_rec, &s_rec);
        for u in [0.0, 100.0, 1e4] {
            let want = -5.0 + (3.0 + 0.99997 * u - 10.0) / 1.00002;
            assert!((c.session_from_device(u) - want).abs() < 1e-9, "{u}");
        }
    }
}
