//! The finger actuator: what the control thread asks of the servo, whatever drives it.
//! One implementation: [`finger::Mx64Finger`], the Dynamixel MX-64(2.0) driver, which runs the
//! same on a real servo and on the simulator's virtual MX-64.
//!
//! The actuator works like the MX-64's current-based position mode (operating mode 5): it moves
//! towards a goal position, and the goal current caps its force. Closing on an object with a goal
//! position beyond it makes the grip force follow the goal current.

pub mod bus;
pub mod discovery;
pub mod finger;
pub mod mx64;
pub mod protocol;

pub use finger::Config;

use crate::units::{Closure, Milliamps};
use std::time::Instant;

/// What the actuator reports once per control tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActuatorStatus {
    pub present_current: Milliamps,
    pub closure: Closure,
    pub torque_enabled: bool,
    pub temperature_c: f32,
    /// The servo's hardware alert (it has shut its torque off); data, not an error, because the
    /// servo still answers and reports its state.
    pub alert: Option<HardwareAlert>,
}

/// The MX-64's hardware error conditions (Hardware Error Status, address 70).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HardwareAlert {
    InputVoltage,
    Overheating,
    MotorEncoder,
    ElectricalShock,
    Overload,
}

impl std::fmt::Display for HardwareAlert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            HardwareAlert::InputVoltage => "input voltage out of range: check the power supply",
            HardwareAlert::Overheating => "overheating: let the servo cool down and lower the grip cap",
            HardwareAlert::MotorEncoder => "motor encoder error: the servo needs service",
            HardwareAlert::ElectricalShock => "electrical shock: check the wiring and power supply",
            HardwareAlert::Overload => "overload: the finger was blocked or the grip cap is too high",
        })
    }
}

/// The servo's hardware error: an alert it raised while answering, or a transaction it refused
/// because of one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HardwareFault {
    #[error("{0}")]
    Alert(HardwareAlert),
    #[error("{0}")]
    Refused(bus::BusError),
    /// No instruction reached the servo within its Bus Watchdog time, so it stopped and takes
    /// no new goals until the watchdog is cleared (which Release does).
    #[error("the servo's bus watchdog fired: it heard nothing from this computer for over {timeout_ms} ms, stopped, and takes no new goals")]
    Watchdog { timeout_ms: u32 },
}

/// A servo on the bus that this driver cannot drive, and how to make it one it can.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Unsupported {
    #[error(
        "servo ID {id} on {port} answers Protocol 1.0, not 2.0. With the factory firmware (model 310) \
         flash the MX(2.0) firmware with DYNAMIXEL Wizard 2.0 (Tools → Firmware Recovery, MX-64); \
         with MX(2.0) firmware set Protocol Type (address 13) back to 2 in DYNAMIXEL Wizard"
    )]
    AnswersProtocol1 { id: u8, port: String },
    #[error(
        "servo ID {id} on {port} is an MX-64 with Protocol 1.0 firmware (model 310): flash the MX(2.0) \
         firmware with DYNAMIXEL Wizard 2.0 (Tools → Firmware Recovery)"
    )]
    Protocol1Firmware { id: u8, port: String },
    #[error("servo ID {id} on {port} is model {model}, not an MX-64(2.0) (model 311)")]
    OtherModel { id: u8, port: String, model: u16 },
}

/// An actuator failure, with the facts of the transaction that failed; the control thread turns
/// it into the Fault state (`control::safety` says how).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActuatorError {
    #[error("servo did not answer: {0}")]
    NoResponse(bus::BusError),
    #[error("servo reported a hardware error: {0}; torque is off until it is rebooted")]
    Hardware(HardwareFault),
    #[error("servo link failed: {0}")]
    Link(bus::BusError),
    #[error("servo link failed: {0}")]
    Unsupported(Unsupported),
}

impl ActuatorError {
    /// Whether the servo itself reported the error (it has dropped its torque).
    pub fn is_hardware(&self) -> bool {
        matches!(self, ActuatorError::Hardware(_))
    }
}

/// The finger's motor, owned by the control thread.
pub trait FingerActuator: Send {
    /// Short name for logs and telemetry ("sim", "mx64").
    fn name(&self) -> &str;
    /// Torque on, in current-based position mode.
    fn enable(&mut self) -> Result<(), ActuatorError>;
    /// Torque off: the tendon goes slack and the finger opens by its own elasticity.
    fn disable(&mut self) -> Result<(), ActuatorError>;
    fn set_goal_position(&mut self, goal: Closure) -> Result<(), ActuatorError>;
    fn set_goal_current(&mut self, goal: Milliamps) -> Result<(), ActuatorError>;
    /// One read of the status block.
    fn read_status(&mut self, now: Instant) -> Result<ActuatorStatus, ActuatorError>;
}
