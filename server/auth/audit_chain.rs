//! The audit log in the database: each line chained to the one before it by a SHA-256 hash, so
//! that a line changed or removed afterwards shows (`sixthfinger audit verify`).

use super::accounts::Accounts;
use super::{digest, Role};
use crate::store::Result;
use crate::units::unix_ms_now;
use serde::Serialize;

/// One line of the audit log.
#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct AuditEntry {
    pub id: i64,
    pub at_ms: i64,
    /// A user name, `token:NAME`, `cli:USER` or `-` (nobody signed in).
    pub actor: String,
    pub role: Option<String>,
    pub address: String,
    pub action: String,
    pub detail: String,
    /// The HTTP status of the answer; null for a command-line change.
    pub status: Option<i64>,
}

/// SHA-256 (hex) of the previous line's hash (empty for the first) and `line`'s fields, as one
/// JSON array: the chain's link for `line`.
pub fn audit_hash(previous: Option<&str>, line: &AuditEntry) -> String {
    let fields = serde_json::json!([
        previous.unwrap_or(""),
        line.id,
        line.at_ms,
        line.actor,
        line.role,
        line.address,
        line.action,
        line.detail,
        line.status
    ]);
    digest(&fields.to_string())
}

/// An audit line with its link in the chain.
#[derive(sqlx::FromRow)]
struct ChainedLine {
    #[sqlx(flatten)]
    line: AuditEntry,
    hash: Option<String>,
}

/// What `verify_audit` found.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct AuditCheck {
    /// Lines whose hash follows from the line before.
    pub chained: usize,
    /// Lines from before the chain (an older version wrote them), at the start of the log.
    pub unchained: usize,
    /// The first line that does not follow: it, or one before it, was changed or removed.
    pub broken: Option<i64>,
}

/// An audit line before it is written.
#[derive(Debug, Clone)]
pub struct NewAudit {
    pub actor: String,
    pub role: Option<Role>,
    pub address: String,
    pub action: String,
    pub detail: String,
    pub status: Option<u16>,
}

impl Accounts {
    /// Appends a line, chained to the one before it. The write lock is taken first (`BEGIN
    /// IMMEDIATE`), so that the service and a command line running beside it chain their lines
    /// one after the other.
    pub async fn audit(&self, e: NewAudit) -> Result<()> {
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let (previous,): (Option<String>,) =
            sqlx::query_as("SELECT (SELECT hash FROM audit ORDER BY id DESC LIMIT 1)").fetch_one(&mut *tx).await?;
        let line = AuditEntry {
            id: 0,
            at_ms: unix_ms_now(),
            actor: e.actor,
            role: e.role.map(|r| r.as_str().to_string()),
            address: e.address,
            action: e.action,
            detail: e.detail,
            status: e.status.map(i64::from),
        };
        let (id,): (i64,) = sqlx::query_as(
            "INSERT INTO audit (at_ms, actor, role, address, action, detail, status) VALUES (?, ?, ?, ?, ?, ?, ?) \
             RETURNING id",
        )
        .bind(line.at_ms)
        .bind(&line.actor)
        .bind(&line.role)
        .bind(&line.address)
        .bind(&line.action)
        .bind(&line.detail)
        .bind(line.status)
        .fetch_one(&mut *tx)
        .await?;
        let hash = audit_hash(previous.as_deref(), &AuditEntry { id, ..line });
        sqlx::query("UPDATE audit SET hash = ? WHERE id = ?").bind(hash).bind(id).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(())
    }

    /// Checks the chain of the whole log: the first line whose hash does not follow from its
    /// fields and the line before it, if any.
    pub async fn verify_audit(&self) -> Result<AuditCheck> {
        let rows: Vec<ChainedLine> = sqlx::query_as(
            "SELECT id, at_ms, actor, role, address, action, detail, status, hash FROM audit ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await?;
        let mut check = AuditCheck::default();
        let mut previous: Option<String> = None;
        for ChainedLine { line, hash } in rows {
            let Some(hash) = hash else {
                if previous.is_none() {
                    check.unchained += 1;
                    continue;
                }
                check.broken = Some(line.id);
                return Ok(check);
            };
            if audit_hash(previous.as_deref(), &line) != hash {
                check.broken = Some(line.id);
                return Ok(check);
            }
            check.chained += 1;
            previous = Some(hash);
        }
        Ok(check)
    }

    /// The newest `limit` lines, before line `before` if given (to page back).
    pub async fn audit_log(&self, limit: i64, before: Option<i64>) -> Result<Vec<AuditEntry>> {
        Ok(sqlx::query_as(
            "SELECT id, at_ms, actor, role, address, action, detail, status FROM audit WHERE id < ? ORDER BY id DESC LIMIT ?",
        )
        .bind(before.unwrap_or(i64::MAX))
        .bind(limit)
        .fetch_all(&self.pool)
        .await?)
    }
}
