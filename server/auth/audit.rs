//! The audit log's writer: requests hand their lines to one task, in order, and never wait on
//! the disk (an e-stop's answer must not wait on a busy database). Reading the log first lets
//! the writer catch up, so an admin sees every line written before they asked.

use super::accounts::Accounts;
use super::audit_chain::NewAudit;
use tokio::sync::{mpsc, oneshot};

/// Lines waiting at most; beyond it (the database has been stuck for long), lines are dropped
/// and the loss is logged.
const QUEUE: usize = 10_000;

enum Message {
    Line(NewAudit),
    Flush(oneshot::Sender<()>),
}

#[derive(Clone)]
pub struct AuditLog {
    tx: mpsc::Sender<Message>,
}

impl AuditLog {
    /// Starts the writer; it ends when the last handle is dropped.
    pub fn spawn(accounts: Accounts) -> AuditLog {
        let (tx, mut rx) = mpsc::channel(QUEUE);
        tokio::spawn(async move {
            while let Some(m) = rx.recv().await {
                match m {
                    Message::Line(line) => {
                        if let Err(e) = accounts.audit(line.clone()).await {
                            tracing::error!("cannot write the audit log ({e}): {line:?}");
                        }
                    }
                    Message::Flush(done) => {
                        let _ = done.send(());
                    }
                }
            }
        });
        AuditLog { tx }
    }

    pub fn record(&self, line: NewAudit) {
        if let Err(e) = self.tx.try_send(Message::Line(line)) {
            tracing::error!("the audit log is {QUEUE} lines behind; a line is lost: {e}");
        }
    }

    /// Waits until every line recorded before this call is written.
    pub async fn flush(&self) {
        let (done, written) = oneshot::channel();
        if self.tx.send(Message::Flush(done)).await.is_ok() {
            let _ = written.await;
        }
    }
}
