//! Physical quantities that cross module boundaries, so a bare integer never has to say what it is.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Motor current in milliamperes (the MX-64 reports it in 3.36 mA steps; that conversion lives in
/// the servo driver, everything above it speaks mA).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Milliamps(pub i32);

impl Milliamps {
    pub const ZERO: Milliamps = Milliamps(0);

    /// Adds `step` without passing `cap`.
    pub fn step_towards_cap(self, step: Milliamps, cap: Milliamps) -> Milliamps {
        Milliamps(self.0.saturating_add(step.0).min(cap.0))
    }
}

impl fmt::Display for Milliamps {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} mA", self.0)
    }
}

/// How far the finger is closed: 0 = fully open (home), 1 = fully closed (end of tendon travel).
#[derive(Clone, Copy, Debug, Default, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Closure(pub f32);

impl Closure {
    pub const OPEN: Closure = Closure(0.0);
    pub const CLOSED: Closure = Closure(1.0);
}

/// Wall-clock time in milliseconds since the Unix epoch, as stored in the database.
pub fn unix_ms_now() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}
