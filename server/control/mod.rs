//! Grasp control: the control thread (`thread.rs`, started and commanded through `handle.rs`)
//! that owns the hardware and the grasp state; the messages it takes and publishes
//! (`messages.rs`); and the pure parts it runs each tick — the grasp state machine (`grasp.rs`),
//! the force policy (`force.rs`), the safety rules (`safety.rs`) — with the therapist's settings,
//! timing statistics and grasp recordings.

pub mod force;
pub mod grasp;
mod handle;
pub mod messages;
pub mod safety;
pub mod stats;
mod thread;
pub mod trial_recording;

pub use handle::{spawn, ControlHandle, ControlSetup, ControlThread, Hardware, InProcess};
pub use messages::{Command, ControlError, Reply, Telemetry};

use crate::validate::{in_range, Invalid};
use serde::{Deserialize, Serialize};

/// `[control]`: the control tick and the grasp's time limits.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Control tick period.
    pub tick_ms: u32,
    /// Closing without touch for this long ends the grasp ("no object").
    pub closing_timeout_ms: u32,
    /// After touch, time at the initial grip current before slip watch starts.
    pub settle_ms: u32,
    /// Opening that takes longer than this raises a fault.
    pub release_timeout_ms: u32,
    /// Touch lost for this long while holding ends the grasp as "contact lost".
    pub contact_lost_ms: u32,
    /// No new tactile frame for this long is a sensor loss.
    pub sensor_timeout_ms: u32,
    /// The control and button threads ask the kernel for a short time slice, so that they wake
    /// on time when models, decodes and viewers keep both cores busy (`os::wakeup`).
    pub short_time_slice: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            tick_ms: 10,
            closing_timeout_ms: 4000,
            settle_ms: 200,
            release_timeout_ms: 3000,
            contact_lost_ms: 300,
            sensor_timeout_ms: 500,
            short_time_slice: true,
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("tick_ms", self.tick_ms, 1, 100)?;
        in_range("closing_timeout_ms", self.closing_timeout_ms, 100, 60_000)?;
        in_range("settle_ms", self.settle_ms, 0, 5_000)?;
        in_range("release_timeout_ms", self.release_timeout_ms, 100, 60_000)?;
        in_range("contact_lost_ms", self.contact_lost_ms, self.tick_ms, 10_000)?;
        in_range("sensor_timeout_ms", self.sensor_timeout_ms, 2 * self.tick_ms, 10_000)
    }
}
