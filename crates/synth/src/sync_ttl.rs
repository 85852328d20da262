//! `synth --sync-ttl`: a hardware sync line in the synthetic rig. The robot drives its standard
//! digital output 0 with pulses at irregular intervals (a seeded 0.3-2 s apart, 0.1 s high),
//! wired to the Glasses 3 sync port, as labs synchronise these two devices:
//!
//! ```text
//! robot/robot_data.csv   the RTDE recipe plus actual_digital_output_bits (decimal bit mask)
//! gaze/eventdata.gz      Glasses 3 events: {"type":"syncport","timestamp":s,"data":{"direction":"in","value":0|1}}
//! ```
//!
//! The robot program sets the output in a control cycle that RTDE reports, so each edge is on a
//! robot row exactly; the glasses stamp the edge on their own clock to the microsecond. Both
//! clocks are the session's (`session.toml`), so `gazeline clocks` must find them again.

use std::io::Write;
use std::path::Path;

use gazeline_base::error::{IoContext, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_base::rng::Rng;

use crate::formats::{self, RtdeRow};
use crate::plan::{SessionPlan, ROBOT_PERIOD_S};

/// The Glasses 3 event file, beside the gaze data.
pub const EVENTS_FILE: &str = "gaze/eventdata.gz";
/// The RTDE column holding the line, and its bit.
pub const COLUMN: &str = "actual_digital_output_bits";
pub const BIT: u32 = 0;
/// How long each pulse stays high.
pub const PULSE_S: f64 = 0.1;

/// The line over the session's robot rows.
pub struct SyncLine {
    /// The rows where the line goes high and where it goes low again.
    pub pulses: Vec<(usize, usize)>,
    /// The line's level at each row (the RTDE column's bit `BIT`).
    pub high: Vec<bool>,
}

impl SyncLine {
    /// The seeded pulses of `plan` over its `rows` robot rows.
    pub fn of(plan: &SessionPlan, rows: usize) -> SyncLine {
        let mut rng = Rng::stream(plan.session_seed(), "sync_ttl");
        let width = (PULSE_S / ROBOT_PERIOD_S).round() as usize;
        let mut pulses = Vec::new();
        let mut k = (rng.uniform(0.3, 2.0) / ROBOT_PERIOD_S) as usize;
        while k + width < rows {
            pulses.push((k, k + width));
            k += (rng.uniform(0.3, 2.0) / ROBOT_PERIOD_S) as usize;
        }
        let mut high = vec![false; rows];
        for &(a, b) in &pulses {
            high[a..b].iter_mut().for_each(|h| *h = true);
        }
        SyncLine { pulses, high }
    }
}

/// Write the glasses' event file: each edge of `line`, at its robot row's time on the gaze
/// clock, to the microsecond.
pub fn write_events(
    plan: &SessionPlan,
    rows: &[RtdeRow],
    line: &SyncLine,
    dir: &Path,
) -> Result<()> {
    let (robot, gaze) = (plan.robot_clock(), plan.gaze_clock());
    let mut events = String::new();
    for &(a, b) in &line.pulses {
        for (k, value) in [(a, 1), (b, 0)] {
            let t_session = robot.session_from_device(rows[k].timestamp);
            let us = (gaze.device_from_session(t_session) * 1e6).round() as u64;
            events.push_str(&format!(
                "{{\"type\":\"syncport\",\"timestamp\":{},\"data\":{{\"direction\":\"in\",\"value\":{value}}}}}\n",
                formats::micros_6dp(us)
            ));
        }
    }
    let path = dir.join(EVENTS_FILE);
    write_atomic(&path, |w| {
        let mut gz = flate2::write::GzEncoder::new(w, flate2::Compression::default());
        gz.write_all(events.as_bytes()).at(&path)?;
        gz.finish().at(&path)?;
        Ok(())
    })
}
