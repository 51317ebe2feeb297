//! The finger actuator on a real (or virtual) MX-64(2.0), in current-based position mode.
//!
//! | step | registers | why |
//! |---|---|---|
//! | init | PING (model 311), Torque Enable 0, Return Delay 0, Operating Mode 5, Current Limit, Profile | EEPROM is writable only with torque off; return delay 0 saves 0.5 ms per answer; the Current Limit bounds every Goal Current, even one reset by a reboot |
//! | close | Goal Position past the object, Goal Current = approach | mode 5 keeps pushing; Goal Current caps the push |
//! | grip | Goal Current | the grip force follows it |
//! | each tick | one READ of 126..146 (Present Current … Present Temperature) | 21 bytes, one round trip; the status packet's alert bit flags hardware errors |
//! | alert | READ Hardware Error Status (70) | which error; the servo has dropped torque |
//! | e-stop / stop | Torque Enable 0 | the tendon slackens, the finger opens |
//! | re-enable after an alert | REBOOT, rewrite goals, Torque Enable 1 | only a reboot clears a hardware-error shutdown |

use super::bus::{Bus, BusError, Port};
use super::mx64::{self, hw_error, TendonRange};
use super::protocol::StatusError;
use super::{ActuatorError, ActuatorStatus, FingerActuator, HardwareAlert, HardwareFault, Unsupported};
use crate::units::{Closure, Milliamps};
use crate::validate::{in_range, Invalid};
use std::time::{Duration, Instant};

impl From<BusError> for ActuatorError {
    fn from(e: BusError) -> ActuatorError {
        match e {
            BusError::Timeout { .. } => ActuatorError::NoResponse(e),
            BusError::Status { error: StatusError::ResultFail, .. } => {
                ActuatorError::Hardware(HardwareFault::Refused(e))
            }
            _ => ActuatorError::Link(e),
        }
    }
}

fn alert_of(bits: u8) -> HardwareAlert {
    if bits & hw_error::OVERLOAD != 0 {
        HardwareAlert::Overload
    } else if bits & hw_error::OVERHEATING != 0 {
        HardwareAlert::Overheating
    } else if bits & hw_error::ELECTRICAL_SHOCK != 0 {
        HardwareAlert::ElectricalShock
    } else if bits & hw_error::MOTOR_ENCODER != 0 {
        HardwareAlert::MotorEncoder
    } else {
        HardwareAlert::InputVoltage
    }
}

/// `[servo]`: the servo on the bus and the finger's tendon range.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Serial port of the U2D2 (ignored by the simulator, which makes its own).
    pub port: String,
    /// Must match the servo's Baud Rate register (57600 from the factory).
    pub baud: u32,
    pub id: u8,
    /// Goal/Present Position of the open finger, ticks.
    pub open_position: i64,
    /// Goal/Present Position of the fully closed finger (end of tendon travel), ticks.
    pub closed_position: i64,
    /// Profile Velocity of moves, 0.229 rpm per unit (0 = unlimited).
    pub profile_velocity: u32,
    /// Profile Acceleration of moves, 214.577 rev/min² per unit (0 = unlimited).
    pub profile_acceleration: u32,
    /// The servo's Bus Watchdog: with torque on, this long without a packet from the service
    /// (dead, hung) stops the servo and makes it refuse new goals. 20 ms steps, 40 to 2540.
    pub bus_watchdog_ms: u32,
}

impl Default for Config {
    fn default() -> Self {
        let range = TendonRange::default();
        Config {
            port: "/dev/ttyUSB0".into(),
            baud: 1_000_000,
            id: 1,
            open_position: range.open,
            closed_position: range.closed,
            profile_velocity: 0,
            profile_acceleration: 0,
            bus_watchdog_ms: 100,
        }
    }
}

/// Fewest ticks between the open and the closed position: less is not a tendon's travel.
const MIN_TRAVEL: i64 = 256;

impl Config {
    pub fn range(&self) -> TendonRange {
        TendonRange { open: self.open_position, closed: self.closed_position }
    }

    pub fn bus_watchdog(&self) -> Duration {
        Duration::from_millis(self.bus_watchdog_ms as u64)
    }

    pub fn profile(&self) -> Profile {
        Profile { velocity: self.profile_velocity, acceleration: self.profile_acceleration }
    }

    /// Checks each value against the MX-64's control table. `needs_port`: a real servo is used.
    pub fn validate(&self, needs_port: bool) -> Result<(), Invalid> {
        in_range("id", self.id as i64, mx64::ID.min, mx64::ID.max)?;
        if !mx64::BAUD_RATES.contains(&self.baud) {
            return Err(Invalid::new(
                "baud",
                self.baud,
                format!("must be one the MX-64 supports: {:?}", mx64::BAUD_RATES),
            ));
        }
        let (lo, hi) = (mx64::GOAL_POSITION.min, mx64::GOAL_POSITION.max);
        let inside = |p: i64| (lo..=hi).contains(&p);
        if (self.closed_position - self.open_position).abs() < MIN_TRAVEL
            || !inside(self.open_position)
            || !inside(self.closed_position)
        {
            return Err(Invalid::new(
                "closed_position",
                self.closed_position,
                format!("open and closed positions must lie within ±{hi} ticks and at least {MIN_TRAVEL} ticks apart"),
            ));
        }
        let v = &mx64::PROFILE_VELOCITY;
        in_range("profile_velocity", self.profile_velocity as i64, v.min, v.max)?;
        let a = &mx64::PROFILE_ACCELERATION;
        in_range("profile_acceleration", self.profile_acceleration as i64, a.min, a.max)?;
        let unit = mx64::BUS_WATCHDOG_UNIT_MS as u32;
        in_range("bus_watchdog_ms", self.bus_watchdog_ms, 2 * unit, mx64::BUS_WATCHDOG.max as u32 * unit)?;
        if self.bus_watchdog_ms % unit != 0 {
            return Err(Invalid::new(
                "bus_watchdog_ms",
                self.bus_watchdog_ms,
                format!("must be a multiple of {unit} ms"),
            ));
        }
        if needs_port && self.port.trim().is_empty() {
            return Err(Invalid::new(
                "port",
                "\"\"",
                "name the U2D2's serial port, e.g. /dev/ttyUSB0 (see `sixthfinger devices`)",
            ));
        }
        Ok(())
    }
}

/// Motion profile of position moves (0 = unlimited): velocity in 0.229 rpm steps, acceleration
/// in 214.577 rev/min² steps. A gentle profile makes closing on a patient's hand less abrupt.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Profile {
    pub velocity: u32,
    pub acceleration: u32,
}

pub struct Mx64Finger<P: Port> {
    bus: Bus<P>,
    id: u8,
    range: TendonRange,
    current_limit: Milliamps,
    goal_current: Milliamps,
    goal_position: Closure,
    torque: bool,
    alert: Option<HardwareAlert>,
    /// The Bus Watchdog time in its 20 ms units (0: off), and whether it has fired.
    watchdog: u8,
    watchdog_fired: bool,
    name: String,
}

impl<P: Port> Mx64Finger<P> {
    /// Finds the servo and puts it in current-based position mode with torque off.
    pub fn init(
        mut bus: Bus<P>,
        id: u8,
        range: TendonRange,
        current_limit: Milliamps,
        profile: Profile,
    ) -> Result<Self, ActuatorError> {
        let port = bus.port().name().to_string();
        let (model, firmware) = match bus.ping(id) {
            Ok(answer) => answer,
            Err(e @ BusError::Timeout { .. }) => {
                if bus.answers_protocol_1(id).unwrap_or(false) {
                    return Err(ActuatorError::Unsupported(Unsupported::AnswersProtocol1 { id, port }));
                }
                return Err(e.into());
            }
            Err(e) => return Err(e.into()),
        };
        match model {
            mx64::MODEL_NUMBER => {}
            mx64::MODEL_NUMBER_PROTOCOL_1 => {
                return Err(ActuatorError::Unsupported(Unsupported::Protocol1Firmware { id, port }))
            }
            other => return Err(ActuatorError::Unsupported(Unsupported::OtherModel { id, port, model: other })),
        }
        let limit_raw = mx64::current_to_raw(current_limit).clamp(0, mx64::CURRENT_LIMIT_MAX);
        // Torque off first: the soft finger opens by its own elasticity, whatever a previous
        // run (killed, hung) left behind. Then the watchdog is cleared, should it have fired.
        bus.write(id, mx64::TORQUE_ENABLE.addr, &[0])?;
        bus.write(id, mx64::BUS_WATCHDOG.addr, &[0])?;
        bus.write(id, mx64::RETURN_DELAY_TIME.addr, &[0])?;
        bus.write(id, mx64::OPERATING_MODE.addr, &[mx64::mode::CURRENT_BASED_POSITION])?;
        bus.write(id, mx64::CURRENT_LIMIT.addr, &mx64::CURRENT_LIMIT.encode(limit_raw))?;
        bus.write(
            id,
            mx64::PROFILE_ACCELERATION.addr,
            &mx64::PROFILE_ACCELERATION.encode(profile.acceleration as i64),
        )?;
        bus.write(id, mx64::PROFILE_VELOCITY.addr, &mx64::PROFILE_VELOCITY.encode(profile.velocity as i64))?;
        let name = format!("mx64 (ID {id}, firmware {firmware}, {port})");
        tracing::info!("servo ready: {name}");
        let mut finger = Mx64Finger {
            bus,
            id,
            range,
            current_limit: mx64::current_from_raw(limit_raw),
            goal_current: Milliamps::ZERO,
            goal_position: Closure::OPEN,
            torque: false,
            alert: None,
            watchdog: 0,
            watchdog_fired: false,
            name,
        };
        // Start from where the finger is, so enabling torque does not move it.
        let status = finger.read_status(Instant::now())?;
        finger.goal_position = status.closure;
        Ok(finger)
    }

    /// Arms the servo's Bus Watchdog: while torque is on, a silence from this computer longer
    /// than `timeout` (rounded down to 20 ms steps, 20 ms to 2.54 s) stops the servo and makes
    /// it refuse new goals, so a dead or hung service cannot keep raising the grip.
    pub fn with_bus_watchdog(mut self, timeout: Duration) -> Result<Self, ActuatorError> {
        self.watchdog = (timeout.as_millis() / mx64::BUS_WATCHDOG_UNIT_MS).clamp(1, 127) as u8;
        self.bus.write(self.id, mx64::BUS_WATCHDOG.addr, &[self.watchdog])?;
        Ok(self)
    }

    /// Clears a fired Bus Watchdog (written 0) and arms it again.
    fn rearm_watchdog(&mut self) -> Result<(), ActuatorError> {
        self.bus.write(self.id, mx64::BUS_WATCHDOG.addr, &[0])?;
        self.bus.write(self.id, mx64::BUS_WATCHDOG.addr, &[self.watchdog])?;
        self.watchdog_fired = false;
        Ok(())
    }

    /// A goal write; a refusal because the watchdog fired is named as such. With the torque
    /// off nothing can move, so there the watchdog is cleared and the goal written: a reset
    /// from the fault (goals first, torque last) goes through.
    fn write_goal(&mut self, addr: u16, bytes: &[u8]) -> Result<(), ActuatorError> {
        match self.bus.write(self.id, addr, bytes) {
            Err(e @ BusError::Status { error: StatusError::Access, .. }) if self.watchdog > 0 => {
                let fired = self.bus.read(self.id, mx64::BUS_WATCHDOG.addr, 1).is_ok_and(|r| r.params[0] == 0xFF);
                if !fired {
                    return Err(e.into());
                }
                if !self.torque {
                    self.rearm_watchdog()?;
                    return self.bus.write(self.id, addr, bytes).map(|_| ()).map_err(Into::into);
                }
                self.watchdog_fired = true;
                let timeout_ms = self.watchdog as u32 * mx64::BUS_WATCHDOG_UNIT_MS as u32;
                Err(ActuatorError::Hardware(HardwareFault::Watchdog { timeout_ms }))
            }
            other => other.map(|_| ()).map_err(Into::into),
        }
    }

    fn write_goal_current(&mut self) -> Result<(), ActuatorError> {
        let raw = mx64::current_to_raw(self.goal_current.min(self.current_limit));
        self.write_goal(mx64::GOAL_CURRENT.addr, &mx64::GOAL_CURRENT.encode(raw))
    }

    fn write_goal_position(&mut self) -> Result<(), ActuatorError> {
        let ticks = self.range.ticks_of(self.goal_position);
        self.write_goal(mx64::GOAL_POSITION.addr, &mx64::GOAL_POSITION.encode(ticks))
    }
}

impl<P: Port> FingerActuator for Mx64Finger<P> {
    fn name(&self) -> &str {
        &self.name
    }

    fn enable(&mut self) -> Result<(), ActuatorError> {
        if self.alert.take().is_some() {
            // Only a reboot clears a hardware-error shutdown; it resets RAM, so the goals are
            // written again before torque comes back.
            self.bus.reboot(self.id)?;
            std::thread::sleep(Duration::from_millis(20));
            self.write_goal_current()?;
            self.write_goal_position()?;
        }
        if self.watchdog_fired {
            self.rearm_watchdog()?;
            self.write_goal_current()?;
            self.write_goal_position()?;
        }
        self.bus.write(self.id, mx64::TORQUE_ENABLE.addr, &[1])?;
        self.torque = true;
        Ok(())
    }

    fn disable(&mut self) -> Result<(), ActuatorError> {
        self.bus.write(self.id, mx64::TORQUE_ENABLE.addr, &[0])?;
        self.torque = false;
        Ok(())
    }

    fn set_goal_position(&mut self, goal: Closure) -> Result<(), ActuatorError> {
        self.goal_position = goal;
        self.write_goal_position()
    }

    fn set_goal_current(&mut self, goal: Milliamps) -> Result<(), ActuatorError> {
        self.goal_current = goal;
        self.write_goal_current()
    }

    fn read_status(&mut self, _now: Instant) -> Result<ActuatorStatus, ActuatorError> {
        // One attempt per tick: the next tick is the retry, and a silent servo must not stall
        // the loop for several timeouts.
        let attempts = std::mem::replace(&mut self.bus.attempts, 1);
        let block = self.bus.read(self.id, mx64::STATUS_BLOCK_START, mx64::STATUS_BLOCK_LEN);
        self.bus.attempts = attempts;
        let block = block?;
        let field = |r: &mx64::Register| r.decode(&block.params[(r.addr - mx64::STATUS_BLOCK_START) as usize..]);
        if block.alert && self.alert.is_none() {
            let bits = self.bus.read(self.id, mx64::HARDWARE_ERROR_STATUS.addr, 1)?.params[0];
            self.alert = Some(alert_of(bits));
            self.torque = false;
        }
        Ok(ActuatorStatus {
            present_current: mx64::current_from_raw(field(&mx64::PRESENT_CURRENT)),
            closure: self.range.closure_of(field(&mx64::PRESENT_POSITION)),
            torque_enabled: self.torque,
            temperature_c: field(&mx64::PRESENT_TEMPERATURE) as f32,
            alert: self.alert,
        })
    }
}
