//! The embedded simulator: one shared mechanical [`physics::World`] seen by a virtual MX-64 on a
//! pseudo-terminal ([`mx64::VirtualMx64`] behind [`pty::PtyServo`], which the real driver talks
//! to) and a simulated camera ([`tactile::sim_source`]). Physics and rendering are kept apart
//! (`physics.rs` vs `gel.rs`) so either can deepen alone.
//!
//! `app` wires it: the devices run on their own threads, and the API holds a [`Sim`] handle for
//! the test hooks (pour, object, faults). The control thread does not know it is simulated. The
//! mutex is held for a few field updates at a time, so no side waits on another for long.

pub mod button;
pub mod gel;
pub mod mx64;
pub mod physics;
pub mod pty;
pub mod tactile;
pub mod wire;

use crate::validate::Invalid;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

/// `[sim]`: the simulated object and camera.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Mass of the simulated object.
    pub object_mass_g: f64,
    /// Static friction coefficient between gel and object.
    pub friction: f64,
    /// Seed of the sensor noise, so simulated runs repeat.
    pub seed: u64,
    /// Simulated camera frame rate.
    pub fps: f64,
    /// Shape of the simulated object where it touches the gel: sphere, cylinder, box, textured.
    pub indenter: gel::Indenter,
}

impl Default for Config {
    fn default() -> Self {
        Config { object_mass_g: 200.0, friction: 0.6, seed: 1, fps: 25.0, indenter: Default::default() }
    }
}

/// Heaviest object the simulated finger is given.
pub const MAX_MASS_G: f64 = 5_000.0;

/// An object's mass: above 0 and at most [`MAX_MASS_G`].
pub fn check_mass(key: &str, grams: f64) -> Result<(), Invalid> {
    if grams > 0.0 && grams <= MAX_MASS_G {
        Ok(())
    } else {
        Err(Invalid::new(key, grams, format!("must be between 0 and {MAX_MASS_G} g")))
    }
}

/// A static friction coefficient: above 0.05 (nothing could be held) and at most 2.
pub fn check_friction(key: &str, friction: f64) -> Result<(), Invalid> {
    if friction > 0.05 && friction <= 2.0 {
        Ok(())
    } else {
        Err(Invalid::new(key, friction, "must be between 0.05 and 2"))
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), Invalid> {
        check_mass("object_mass_g", self.object_mass_g)?;
        check_friction("friction", self.friction)?;
        if !(self.fps >= 1.0 && self.fps <= 120.0) {
            return Err(Invalid::new("fps", self.fps, "must be between 1 and 120"));
        }
        Ok(())
    }
}

/// Faults the simulator can inject, to exercise the controller's fault handling.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimFaults {
    /// The tactile sensor stops delivering frames (cable pulled).
    pub sensor_disconnected: bool,
    /// The servo stops answering.
    pub servo_silent: bool,
    /// The servo reports an overload hardware error and drops torque.
    pub servo_overload: bool,
    /// The servo's answers arrive with a broken CRC (virtual MX-64 on a pty only).
    pub servo_corrupt_crc: bool,
    /// The next this many answers are lost on the wire, as in a burst of line noise; then the
    /// servo answers again (virtual MX-64 on a pty only; counts down as answers are lost).
    pub servo_lose_answers: u32,
    /// The patient's virtual button is unplugged.
    pub button_unplugged: bool,
}

/// Requests to the simulator, sent through the control thread.
#[derive(Clone, Debug, PartialEq)]
pub enum SimCommand {
    /// Adds mass to the object (water poured into the held cup).
    Pour {
        grams: f64,
    },
    /// Replaces the object's mass and friction.
    SetObject {
        mass_g: f64,
        friction: f64,
    },
    SetFaults(SimFaults),
}

/// What the simulator reports back about its object and faults.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimStatus {
    pub object_mass_g: f64,
    pub friction: f64,
    pub faults: SimFaults,
}

/// The state both simulated devices share.
#[derive(Debug)]
pub struct SimState {
    pub world: physics::World,
    pub faults: SimFaults,
    /// The object's shape where it touches the gel (the closed-loop evaluation's camera draws it).
    pub indenter: gel::Indenter,
}

/// A handle on the shared simulator state; time is seconds since `epoch`.
#[derive(Clone)]
pub struct Sim {
    state: Arc<Mutex<SimState>>,
    epoch: Instant,
}

impl Sim {
    pub fn new(config: &Config, epoch: Instant) -> Sim {
        let world = physics::World::new(config.object_mass_g / 1000.0, config.friction);
        Sim {
            state: Arc::new(Mutex::new(SimState { world, faults: SimFaults::default(), indenter: config.indenter })),
            epoch,
        }
    }

    /// Locks the state after advancing the physics to `now`.
    pub fn at(&self, now: Instant) -> MutexGuard<'_, SimState> {
        let mut s = self.lock();
        s.world.advance_to(now.saturating_duration_since(self.epoch).as_secs_f64());
        s
    }

    fn lock(&self) -> MutexGuard<'_, SimState> {
        // A panic while holding the lock leaves plain numbers behind: keep using them.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn seconds(&self, now: Instant) -> f64 {
        now.saturating_duration_since(self.epoch).as_secs_f64()
    }

    /// Applies a command; values were validated by the caller.
    pub fn apply(&self, cmd: &SimCommand) -> SimStatus {
        let mut s = self.lock();
        match *cmd {
            SimCommand::Pour { grams } => s.world.object.mass_kg += grams / 1000.0,
            SimCommand::SetObject { mass_g, friction } => {
                s.world.object.mass_kg = mass_g / 1000.0;
                s.world.object.friction = friction;
            }
            SimCommand::SetFaults(f) => s.faults = f,
        }
        drop(s);
        self.status()
    }

    pub fn status(&self) -> SimStatus {
        let s = self.lock();
        SimStatus {
            object_mass_g: (s.world.object.mass_kg * 1000.0 * 10.0).round() / 10.0,
            friction: s.world.object.friction,
            faults: s.faults,
        }
    }
}
