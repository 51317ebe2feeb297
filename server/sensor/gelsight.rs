//! The GelSight Mini: its `[gelsight]` section, and (cargo feature `gelsight`) its capture over
//! V4L2 in [`camera`].

use crate::validate::{in_range, Invalid};
use serde::{Deserialize, Serialize};

#[cfg(feature = "gelsight")]
mod camera;
#[cfg(feature = "gelsight")]
pub use camera::source;

/// `[gelsight]`: which camera, its fixed exposure and white balance, and when it counts as lost.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Which camera: "auto" (the first GelSight Mini, by USB id 0c45:636d or name), a piece of
    /// its V4L2 name (e.g. the serial "28DJ-3ENE"), a USB id "vvvv:pppp", or a /dev path.
    pub device: String,
    /// No frame for this long counts as a lost sensor (the camera delivers 25 frames a second).
    pub stall_ms: u32,
    /// Manual exposure (V4L2 exposure_absolute, 100 µs units) with auto exposure off.
    pub exposure: i64,
    /// Manual white balance temperature, kelvin, with auto white balance off.
    pub white_balance_k: i64,
    /// First wait before reopening a lost camera; it doubles up to `reconnect_max_ms`.
    pub reconnect_first_ms: u32,
    pub reconnect_max_ms: u32,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            device: "auto".into(),
            stall_ms: 100,
            exposure: 180,
            white_balance_k: 4500,
            reconnect_first_ms: 20,
            reconnect_max_ms: 1000,
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("stall_ms", self.stall_ms, 20, 10_000)?;
        in_range("reconnect_first_ms", self.reconnect_first_ms, 1, 10_000)?;
        in_range("reconnect_max_ms", self.reconnect_max_ms, self.reconnect_first_ms, 60_000)?;
        if !(2_000..=10_000).contains(&self.white_balance_k) {
            return Err(Invalid::new("white_balance_k", self.white_balance_k, "must be between 2000 and 10000 K"));
        }
        in_range("exposure", self.exposure, 1, 10_000)
    }
}
