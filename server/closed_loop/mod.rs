//! `sixthfinger eval closed-loop`: the paper's experiment on the simulator, in closed loop. The
//! real control loop ([`crate::control::InProcess`]: grasp machine, force policy, safety rules)
//! runs with the chosen detectors on the gel renderer's frames at 25 fps and drives the virtual
//! MX-64 through the real driver, over an in-process port; all of it on a virtual clock that
//! skips the waits, so it runs faster than real time while every computation costs what it
//! costs (or, `deterministic`, nothing, so that a run repeats exactly).
//!
//! Each grasp: the object is put in the hand (randomised placement, friction, lift), Start is
//! pressed, the patient lifts; during the hold the arm jerks once (a disturbance of a part of the
//! weight); Release is pressed. A pour adds water to the held cup instead. What counts, and how,
//! is in `docs/evaluation.md`; the JSON keys of [`Report`] are an interface.

pub mod faults;
pub mod objects;
mod record;
mod report;
mod rig;
mod runner;

use crate::clock::{Clock, VirtualClock};
use crate::control::{Command, ControlSetup, Hardware, InProcess};
use crate::domain::settings::GraspSettings;
use crate::domain::trial::{EndReason, Record};
use crate::eval::EvalError;
use crate::servo::bus::Bus;
use crate::servo::finger::Mx64Finger;
use crate::servo::mx64::TendonRange;
use crate::sim::mx64::VirtualMx64;
use crate::sim::physics::{World, G};
use crate::sim::tactile::{ExposureLog, PathStats, VirtualCamera};
use crate::sim::wire::{InProcessServo, PortFault};
use crate::sim::{Config as SimConfig, Sim};
use crate::units::Milliamps;
use objects::{ObjectSpec, OBJECTS};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use report::*;
pub use report::{GraspOutcome, ObjectResult, PathReport, Report};
pub use rig::FRAMES_COUNTED;
use rig::*;
pub(crate) use rig::{Rig, Rng};
pub use runner::run;

/// What to run.
#[derive(Clone, Debug)]
pub struct Options {
    pub seed: u64,
    pub grasps_per_object: usize,
    pub pours: usize,
    pub detector: String,
    pub models_dir: PathBuf,
    pub settings: GraspSettings,
    /// Work takes no virtual time: the run repeats exactly, and the latencies leave out what
    /// the detectors and the driver cost.
    pub deterministic: bool,
    /// Objects run side by side on this many threads.
    pub threads: usize,
    /// Only these objects (by name); empty: all of them.
    pub objects: Vec<String>,
    /// Frames take the real sensor's path: the camera's 3280×2464 MJPEG, its USB transfer and
    /// the decode (`sim::tactile::VirtualCamera::real_path`).
    pub real_path: bool,
    /// With `real_path`: decode each frame while its bytes arrive, a what-if the camera's
    /// driver does not offer (`sim::tactile::VirtualCamera::overlap_decode`).
    pub overlap_decode: bool,
    /// Record every grasp's frames as the detectors saw them (as rendered, or decoded on the
    /// real path), with their ground truth, under this folder, as a labelled dataset for
    /// training ([`record`]).
    pub record: Option<PathBuf>,
    /// The virtual MX-64's Bus Watchdog: the servo configuration's (`[servo] bus_watchdog_ms`).
    pub bus_watchdog: Duration,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            seed: 1,
            grasps_per_object: 30,
            pours: 30,
            detector: "baseline".into(),
            models_dir: crate::eval::default_models_dir(),
            settings: GraspSettings::default(),
            deterministic: false,
            threads: 1,
            objects: Vec::new(),
            real_path: false,
            overlap_decode: false,
            record: None,
            bus_watchdog: crate::servo::finger::Config::default().bus_watchdog(),
        }
    }
}
