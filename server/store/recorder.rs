//! The task that owns database writes for the control thread: it drains the record queue in
//! order, so the control loop never waits on the disk.

use super::Store;
use crate::domain::trial::{Event, EventKind, Record};
use std::time::Instant;
use tokio::sync::{broadcast, mpsc};

/// Runs until the control thread drops its sender, then returns after the last record is written.
pub async fn run(store: Store, mut records: mpsc::Receiver<Record>, events: broadcast::Sender<Event>, epoch: Instant) {
    while let Some(record) = records.recv().await {
        let result = store.apply(&record).await;
        let t_ms = epoch.elapsed().as_millis() as u64;
        match (result, &record) {
            (Ok(()), Record::GraspEnded { id, reason, .. }) => {
                let message = format!("grasp #{id} saved ({}): log its outcome", reason.as_str());
                let _ = events.send(Event {
                    t_ms,
                    grasp_id: Some(*id),
                    kind: EventKind::GraspSaved,
                    message,
                    current_ma: None,
                });
            }
            (Ok(()), _) => {}
            (Err(e), _) => {
                tracing::error!("could not save {record:?}: {e}");
                let message = format!("could not save to the database: {e}; check the disk");
                let _ = events.send(Event { t_ms, grasp_id: None, kind: EventKind::Fault, message, current_ma: None });
            }
        }
    }
}
