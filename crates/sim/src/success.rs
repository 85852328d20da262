//! Success per subtask as the paper counts it (Fig. accuracy): each subtask counts only when
//! every one before it succeeded, so the four rates never increase along the task.
//!
//! - `green_pick`: the green apple is grasped.
//! - `green_place`: after that, it is let go onto the target plate (`plate_right`).
//! - `red_pick`: after that, the red apple is grasped.
//! - `red_place`: after that, the red apple is let go onto the plate that held the green apple.
//!
//! An apple let go elsewhere may be picked again within the time limit; the trial is decided
//! when the red apple is let go after a counted red pick (on the right plate or not), or at the
//! time limit.

use serde::Serialize;

use gazeline_synth::scene::TARGET_PLATE;
use gazeline_synth::SUBTASKS;

use crate::env::{AppleId, Event};

/// One trial's outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Outcome {
    pub green_pick: bool,
    pub green_place: bool,
    pub red_pick: bool,
    pub red_place: bool,
    /// The red apple was let go after a counted red pick: nothing later can change the outcome.
    pub decided: bool,
    /// The step at which each counted subtask succeeded.
    pub steps: [Option<usize>; 4],
}

impl Outcome {
    /// In [`SUBTASKS`] order.
    pub fn as_array(&self) -> [bool; 4] {
        [
            self.green_pick,
            self.green_place,
            self.red_pick,
            self.red_place,
        ]
    }

    /// Take one gripper event of `step` into account; `green_plate` is the plate that held the
    /// green apple at the start.
    pub fn observe(&mut self, event: Event, step: usize, green_plate: usize) {
        if self.decided {
            return;
        }
        match event {
            Event::Grasped(AppleId::Green) if !self.green_pick => {
                self.green_pick = true;
                self.steps[0] = Some(step);
            }
            Event::Released {
                apple: AppleId::Green,
                plate,
            } if self.green_pick && !self.green_place && plate == Some(TARGET_PLATE) => {
                self.green_place = true;
                self.steps[1] = Some(step);
            }
            Event::Grasped(AppleId::Red) if self.green_place && !self.red_pick => {
                self.red_pick = true;
                self.steps[2] = Some(step);
            }
            Event::Released {
                apple: AppleId::Red,
                plate,
            } if self.red_pick => {
                self.decided = true;
                if plate == Some(green_plate) {
                    self.red_place = true;
                    self.steps[3] = Some(step);
                }
            }
            _ => {}
        }
    }
}

/// A success rate with its 95 % Wilson score interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rate {
    pub successes: usize,
    pub trials: usize,
    pub rate: f64,
    pub ci95_low: f64,
    pub ci95_high: f64,
}

/// The Wilson score interval (z = 1.96): unlike the normal approximation it stays inside
/// [0, 1] and is honest at 0 or N successes, which small trial counts hit often.
pub fn wilson(successes: usize, trials: usize) -> Rate {
    if trials == 0 {
        return Rate {
            successes,
            trials,
            rate: 0.0,
            ci95_low: 0.0,
            ci95_high: 1.0,
        };
    }
    let z = 1.959_963_984_540_054_f64;
    let n = trials as f64;
    let p = successes as f64 / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    Rate {
        successes,
        trials,
        rate: p,
        // At 0 or N successes the bound is exactly 0 or 1 (the formula leaves rounding there).
        ci95_low: if successes == 0 {
            0.0
        } else {
            (centre - half).max(0.0)
        },
        ci95_high: if successes == trials {
            1.0
        } else {
            (centre + half).min(1.0)
        },
    }
}

/// Per-subtask rates over a set of outcomes, in [`SUBTASKS`] order.
pub fn rates(outcomes: &[Outcome]) -> [Rate; 4] {
    [0, 1, 2, 3].map(|k| {
        let s = outcomes.iter().filter(|o| o.as_array()[k]).count();
        wilson(s, outcomes.len())
    })
}

/// Subtask names, in the order of [`Outcome::as_array`].
pub fn subtask_names() -> [&'static str; 4] {
    SUBTASKS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_known_values() {
        // 14/21 (the paper's 66.7 %): 0.454 .. 0.828.
        let r = wilson(14, 21);
        assert!((r.rate - 0.6667).abs() < 1e-3);
        assert!((r.ci95_low - 0.4537).abs() < 2e-3, "{r:?}");
        assert!((r.ci95_high - 0.8281).abs() < 2e-3, "{r:?}");
        // Exactly 0 and 1 at the ends (the formula alone gives 7e-18 at 0 of 50).
        assert_eq!(wilson(0, 50).ci95_low, 0.0);
        assert_eq!(wilson(50, 50).ci95_high, 1.0);
        let z = wilson(0, 10);
        assert_eq!(z.ci95_low, 0.0);
        assert!((z.ci95_high - 0.2775).abs() < 2e-3, "{z:?}");
    }

    #[test]
    fn subtasks_count_only_in_order() {
        let mut o = Outcome::default();
        // Red grasped before the green is placed: not a red pick.
        o.observe(Event::Grasped(AppleId::Red), 1, 0);
        o.observe(
            Event::Released {
                apple: AppleId::Red,
                plate: Some(0),
            },
            2,
            0,
        );
        assert_eq!(o.as_array(), [false; 4]);
        o.observe(Event::Grasped(AppleId::Green), 3, 0);
        o.observe(
            Event::Released {
                apple: AppleId::Green,
                plate: None,
            },
            4,
            0,
        );
        o.observe(Event::Grasped(AppleId::Green), 5, 0);
        o.observe(
            Event::Released {
                apple: AppleId::Green,
                plate: Some(TARGET_PLATE),
            },
            6,
            0,
        );
        o.observe(Event::Grasped(AppleId::Red), 7, 0);
        o.observe(
            Event::Released {
                apple: AppleId::Red,
                plate: Some(1),
            },
            8,
            0,
        );
        assert_eq!(o.as_array(), [true, true, true, false]);
        assert!(o.decided);
        o.observe(Event::Grasped(AppleId::Red), 9, 0);
        o.observe(
            Event::Released {
                apple: AppleId::Red,
                plate: Some(0),
            },
            10,
            0,
        );
        assert!(!o.red_place, "decided trials do not change");
    }
}
