//! The finger actuator: what the control thread asks of the servo, whatever drives it.
//! Today: the simulated finger (`crate::sim::finger`); the Dynamixel MX-64 driver joins here.
//!
//! The actuator works like the MX-64's current-based position mode (operating mode 5): it moves
//! towards a goal position, and the goal current caps its force. Closing on an object with a goal
//! position beyond it makes the grip force follow the goal current.

pub mod bus;
pub mod discovery;
pub mod finger;
pub mod mx64;
pub mod protocol;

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

/// An actuator failure; the control thread turns it into the Fault state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActuatorError {
    #[error("servo did not answer: {0}")]
    NoResponse(String),
    #[error("servo reported a hardware error: {0}; torque is off until it is rebooted")]
    Hardware(String),
    #[error("servo link failed: {0}")]
    Link(String),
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
