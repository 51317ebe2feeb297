//! A grasp trial as it is logged and kept: its events and how it ended, and the records the
//! control thread hands to the store. Both sides import these; neither imports the other.

use crate::domain::settings::GraspSettings;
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
    GraspStarted {
        id: i64,
        at_ms: i64,
        object_id: Option<i64>,
        patient_id: Option<i64>,
        settings: GraspSettings,
        /// The detectors and model files that judge the grasp.
        detectors: std::sync::Arc<crate::provenance::Provenance>,
    },
    Event {
        grasp_id: i64,
        at_ms: i64,
        kind: EventKind,
        message: String,
        current: Option<Milliamps>,
    },
    GraspEnded {
        id: i64,
        at_ms: i64,
        reason: EndReason,
        peak_current: Milliamps,
        slip_count: u32,
    },
}

/// The control thread's queue of records to the store: bounded, so that a stuck database cannot
/// grow it without end, and never blocking the control loop. A record that finds it full is
/// dropped and counted; the count is in the telemetry, and the dashboard raises an alarm.
#[derive(Clone, Debug)]
pub struct RecordQueue {
    tx: tokio::sync::mpsc::Sender<Record>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

/// Records the queue holds at most (hours of a grasp's events at their usual rate).
pub const RECORD_QUEUE: usize = 4096;

impl RecordQueue {
    pub fn new(capacity: usize) -> (RecordQueue, tokio::sync::mpsc::Receiver<Record>) {
        let (tx, rx) = tokio::sync::mpsc::channel(capacity);
        (RecordQueue { tx, dropped: Default::default() }, rx)
    }

    /// Queues `record` without waiting; a full queue drops it (counted and logged).
    pub fn push(&self, record: Record) {
        use tokio::sync::mpsc::error::TrySendError;
        match self.tx.try_send(record) {
            Ok(()) => {}
            Err(TrySendError::Full(r)) => {
                let n = self.dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                tracing::error!("the database is not keeping up: record queue full, {n} record(s) lost so far: {r:?}");
            }
            // The store has stopped (shutdown): nothing can be kept any more.
            Err(TrySendError::Closed(_)) => {}
        }
    }

    /// Records lost because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_blocking() {
        let (q, mut rx) = RecordQueue::new(2);
        let event =
            || Record::Event { grasp_id: 1, at_ms: 0, kind: EventKind::Slip, message: String::new(), current: None };
        for _ in 0..5 {
            q.push(event());
        }
        assert_eq!(q.dropped(), 3);
        assert!(rx.try_recv().is_ok() && rx.try_recv().is_ok() && rx.try_recv().is_err(), "the first two are kept");
    }
}
