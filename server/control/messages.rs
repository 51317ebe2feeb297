//! What goes in and out of the control thread: the commands it takes (each with where to send
//! its answer), why it refuses one, and the telemetry it publishes every tick.

use super::grasp::{CommandError, GraspState};
use super::stats::{LatencyStats, TickStats};
use crate::domain::settings::GraspSettings;
use crate::servo::ActuatorError;
use crate::units::{Closure, Milliamps};
use serde::Serialize;
use tokio::sync::oneshot;

/// The latest state of the finger, published every tick.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Telemetry {
    pub tick: u64,
    /// Milliseconds since the service started.
    pub t_ms: u64,
    pub state: GraspState,
    pub fault: Option<String>,
    /// Set while the tactile sensor is gone: why, and what the finger does meanwhile.
    pub sensor_alarm: Option<String>,
    /// Records lost because the database did not keep up (the dashboard raises an alarm).
    pub records_lost: u64,
    /// Why grasps are not being recorded (the disk is under its free-space floor), if so.
    pub recording_alarm: Option<String>,
    pub grasp_id: Option<i64>,
    pub object_id: Option<i64>,
    pub patient_id: Option<i64>,
    pub goal_current_ma: Milliamps,
    pub present_current_ma: Milliamps,
    pub closure: Closure,
    pub temperature_c: f32,
    pub touch: f32,
    pub slip: f32,
    pub in_contact: bool,
    pub slip_count: u32,
    pub peak_current_ma: Milliamps,
    pub frame_seq: Option<u64>,
    pub frame_age_ms: Option<f64>,
    pub tick_stats: TickStats,
    pub latency: LatencyStats,
    pub sensor: String,
    pub servo: String,
    pub touch_detector: &'static str,
    pub slip_detector: &'static str,
    pub settings: GraspSettings,
    /// The patient's button: whether it is there and what its last press did.
    pub button: ButtonTelemetry,
}

/// The patient's button as the dashboard shows it.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ButtonTelemetry {
    /// Whether a button is configured (or simulated) at all.
    pub configured: bool,
    pub connected: bool,
    /// The device's name when connected; why it is not otherwise.
    pub detail: String,
    /// Set when a button that was there went away: the dashboard raises it.
    pub alarm: Option<String>,
    /// When the last press came (`t_ms`), and what it did.
    pub last_press_t_ms: Option<u64>,
    pub last_press: Option<String>,
}

/// What the patient did with their button (`crate::trigger`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ButtonPress {
    /// Pressed and let go before the long-press time.
    Click,
    /// Held for the long-press time (reported then, not when let go).
    Long,
}

impl ButtonPress {
    pub fn as_str(self) -> &'static str {
        match self {
            ButtonPress::Click => "press",
            ButtonPress::Long => "long press",
        }
    }
}

/// Whether the patient's button is there.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ButtonLink {
    pub connected: bool,
    /// The device's name when connected; why not otherwise.
    pub detail: String,
    /// The device that was the button before, where another one has become it.
    #[serde(skip)]
    pub changed_from: Option<String>,
}

/// What a press of the patient's button did.
#[derive(Clone, Debug, PartialEq)]
pub enum ButtonOutcome {
    Started(i64),
    Released(i64),
    /// Nothing, and why.
    Ignored(String),
}

impl std::fmt::Display for ButtonOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ButtonOutcome::Started(id) => write!(f, "started grasp #{id}"),
            ButtonOutcome::Released(id) => write!(f, "released grasp #{id}"),
            ButtonOutcome::Ignored(why) => write!(f, "did nothing: {why}"),
        }
    }
}

/// Why the control thread did not do what was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error(transparent)]
    Refused(#[from] CommandError),
    #[error("no tactile frame has arrived yet: the sensor is not delivering images, so touch cannot be detected")]
    NoFrame,
    #[error("the tactile sensor is gone ({0})")]
    SensorLost(String),
    #[error("the servo refused: {0}")]
    Actuator(#[from] ActuatorError),
    #[error(
        "e-stop pressed, but the servo did not take the torque-off ({0}): the finger may still be gripping; \
         switch the servo's power off"
    )]
    TorqueOffFailed(ActuatorError),
    #[error("the control thread is busy; try again")]
    Busy,
    #[error("the control thread has stopped (see the service log); restart the service")]
    Stopped,
}

pub type Reply<T> = oneshot::Sender<Result<T, ControlError>>;

/// Requests to the control thread; each carries where to send its answer.
pub enum Command {
    StartGrasp {
        object_id: Option<i64>,
        patient_id: Option<i64>,
        reply: Reply<i64>,
    },
    Release {
        reply: Reply<()>,
    },
    /// A press of the patient's button; the thread decides what it does.
    Button {
        press: ButtonPress,
        reply: Reply<ButtonOutcome>,
    },
    /// The patient's button came or went.
    ButtonLink {
        link: ButtonLink,
        reply: Reply<()>,
    },
    /// Already validated by the caller.
    UpdateSettings {
        settings: GraspSettings,
        reply: Reply<()>,
    },
    Shutdown,
}
