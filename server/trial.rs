//! A grasp trial as it is logged and kept: its events and how it ended, and the records the
//! control thread hands to the store. Both sides import these; neither imports the other.

use crate::control::settings::GraspSettings;
use crate::units::Milliamps;
use serde::Serialize;

/// How a grasp ended, as stored with its trial.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// Released on command.
    Released,
    /// Closed fully, or for too long, without touching anything.
    NoContact,
    /// Contact was lost while holding (the object fell).
    ContactLost,
    EStop,
    Fault,
    /// The service stopped during the grasp.
    Aborted,
}

impl EndReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            EndReason::Released => "released",
            EndReason::NoContact => "no_contact",
            EndReason::ContactLost => "contact_lost",
            EndReason::EStop => "estop",
            EndReason::Fault => "fault",
            EndReason::Aborted => "aborted",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    State,
    Touch,
    Slip,
    ForceStep,
    Fault,
    GraspSaved,
    Info,
    /// Something needs attention but the grasp goes on (the tactile sensor is gone).
    Alarm,
}

/// One line of a grasp's event log, as viewers see it.
#[derive(Clone, Debug, Serialize)]
pub struct Event {
    /// Milliseconds since the service started.
    pub t_ms: u64,
    pub grasp_id: Option<i64>,
    pub kind: EventKind,
    pub message: String,
    pub current_ma: Option<Milliamps>,
}

/// What the control thread asks the store to persist, in order.
#[derive(Clone, Debug)]
pub enum Record {
    GraspStarted { id: i64, at_ms: i64, object_id: Option<i64>, patient_id: Option<i64>, settings: GraspSettings },
    Event { grasp_id: i64, at_ms: i64, kind: EventKind, message: String, current: Option<Milliamps> },
    GraspEnded { id: i64, at_ms: i64, reason: EndReason, peak_current: Milliamps, slip_count: u32 },
}
