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
use gazeline_base::fsutil::{write_atomic, write_bytes_atomic};
use gazeline_base::rng::Rng;

use crate::formats;
use crate::plan::{SessionPlan, ROBOT_PERIOD_S};

/// The Glasses 3 event file, beside the gaze data.
pub const EVENTS_FILE: &str = "gaze/eventdata.gz";
/// The RTDE column holding the line, and its bit.
pub const COLUMN: &str = "actual_digital_output_bits";
pub const BIT: u32 = 0;
/// How long each pulse stays high.
pub const PULSE_S: f64 = 0.1;

/// The robot rows where the line goes high and where it goes low again.
pub fn pulses(plan: &SessionPlan, rows: usize) -> Vec<(usize, usize)> {
    let mut rng = Rng::stream(plan.session_seed(), "sync_ttl");
    let width = (PULSE_S / ROBOT_PERIOD_S).round() as usize;
    let mut out = Vec::new();
    let mut k = (rng.uniform(0.3, 2.0) / ROBOT_PERIOD_S) as usize;
    while k + width < rows {
        out.push((k, k + width));
        k += (rng.uniform(0.3, 2.0) / ROBOT_PERIOD_S) as usize;
    }
    out
}

/// Write the robot CSV with the output column and the glasses' event file (replacing the
/// robot CSV `write_session` wrote).
pub fn write(plan: &SessionPlan, dir: &Path) -> Result<()> {
    let rows = plan.robot_rows();
    let pulses = pulses(plan, rows.len());
    let mut high = vec![false; rows.len()];
    for &(a, b) in &pulses {
        high[a..b].iter_mut().for_each(|h| *h = true);
    }
    let eol = formats::rtde_line_ending(plan.windows_line_endings());
    let mut s = String::with_capacity(rows.len() * 310);
    s.push_str(&formats::rtde_header().join(" "));
    s.push(' ');
    s.push_str(COLUMN);
    s.push_str(eol);
    let mut line = String::new();
    for (row, h) in rows.iter().zip(&high) {
        line.clear();
        formats::push_rtde_row(&mut line, row, eol);
        s.push_str(line.trim_end_matches(['\r', '\n']));
        s.push_str(if *h { " 1" } else { " 0" });
        s.push_str(eol);
    }
    write_bytes_atomic(&dir.join(crate::plan::ROBOT_FILE), s.as_bytes())?;

    let (robot, gaze) = (plan.robot_clock(), plan.gaze_clock());
    let mut events = String::new();
    for &(a, b) in &pulses {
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
