//! Clock mappings: every device records on its own clock; `session.toml` says how each maps to
//! session time. `t_session = offset_s + t_device * (1 + drift_ppm * 1e-6)`.

use serde::{Deserialize, Serialize};

/// How one device clock maps onto session time (seconds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockMap {
    /// Added to the (drift-corrected) device time, in seconds.
    pub offset_s: f64,
    /// Rate error of the device clock in parts per million: a device that runs fast by 20 ppm
    /// has `drift_ppm = -20` so that session time advances at the true rate.
    #[serde(default)]
    pub drift_ppm: f64,
}

impl ClockMap {
    pub const IDENTITY: ClockMap = ClockMap {
        offset_s: 0.0,
        drift_ppm: 0.0,
    };

    /// `session_from_device(t_device)`.
    pub fn session_from_device(&self, t_device_s: f64) -> f64 {
        self.offset_s + t_device_s * (1.0 + self.drift_ppm * 1e-6)
    }

    /// The inverse: the device time that maps to `t_session_s`.
    pub fn device_from_session(&self, t_session_s: f64) -> f64 {
        (t_session_s - self.offset_s) / (1.0 + self.drift_ppm * 1e-6)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_with_drift() {
        let c = ClockMap {
            offset_s: -15327.25,
            drift_ppm: 40.0,
        };
        let t = 15330.0;
        let s = c.session_from_device(t);
        assert!((s - (-15327.25 + 15330.0 * 1.00004)).abs() < 1e-9);
        assert!((c.device_from_session(s) - t).abs() < 1e-9);
    }
}
