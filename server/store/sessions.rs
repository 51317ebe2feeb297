//! Therapy sessions: a therapist's time with one patient. One is open at a time; the grasps
//! started and the trials logged while it is open belong to it (`Store::apply` and
//! `Store::add_trial` attach them).

use super::{text, unique, Result, Store, StoreError};
use crate::units::unix_ms_now;
use serde::{Deserialize, Serialize};

/// The side of the patient's body the stroke affected: the hand the finger is worn on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    fn as_str(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewSession {
    pub patient_id: i64,
    pub affected_side: Side,
    #[serde(default)]
    pub notes: String,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct TherapySession {
    pub id: i64,
    pub patient_id: i64,
    pub patient_code: String,
    /// The account that opened it.
    pub therapist: String,
    pub affected_side: String,
    pub notes: String,
    pub started_at_ms: i64,
    /// Null while it is open.
    pub ended_at_ms: Option<i64>,
    pub grasps: i64,
    pub trials: i64,
    pub successes: i64,
}

const SESSION_SELECT: &str =
    "SELECT s.id, s.patient_id, p.code AS patient_code, s.therapist, s.affected_side, s.notes, \
     s.started_at_ms, s.ended_at_ms, \
     (SELECT COUNT(*) FROM grasps g WHERE g.session_id = s.id) AS grasps, \
     (SELECT COUNT(*) FROM trials t WHERE t.session_id = s.id) AS trials, \
     (SELECT COUNT(*) FROM trials t WHERE t.session_id = s.id AND t.outcome = 'success') AS successes \
     FROM therapy_sessions s JOIN patients p ON p.id = s.patient_id";

impl Store {
    /// Opens a session for a patient, run by `therapist`; refused while another is open.
    pub async fn open_session(&self, s: &NewSession, therapist: &str) -> Result<TherapySession> {
        let notes = text::notes("notes", &s.notes)?;
        let known: Option<(i64,)> = sqlx::query_as("SELECT id FROM patients WHERE id = ?")
            .bind(s.patient_id)
            .fetch_optional(&self.pool)
            .await?;
        if known.is_none() {
            return Err(StoreError::Invalid {
                field: "patient_id",
                message: format!("no patient #{}: add the patient first", s.patient_id),
            });
        }
        if let Some(open) = self.current_session().await? {
            return Err(StoreError::Conflict {
                field: "session",
                message: format!(
                    "session #{} with patient {} (opened by {}) is still open: close it first",
                    open.id, open.patient_code, open.therapist
                ),
            });
        }
        let r: std::result::Result<(i64,), _> = sqlx::query_as(
            "INSERT INTO therapy_sessions (patient_id, therapist, affected_side, notes, started_at_ms) \
             VALUES (?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(s.patient_id)
        .bind(therapist)
        .bind(s.affected_side.as_str())
        .bind(notes)
        .bind(unix_ms_now())
        .fetch_one(&self.pool)
        .await;
        // Two opened at the same moment: the index keeps one.
        let (id,) = unique(r, "session", || "another session was opened just now: close it first".to_string())?;
        self.session(id).await
    }

    /// Closes session `id`; a closed one is refused, so that its end time stays the first.
    pub async fn close_session(&self, id: i64) -> Result<TherapySession> {
        let session = self.session(id).await?;
        if session.ended_at_ms.is_some() {
            return Err(StoreError::Conflict { field: "session", message: format!("session #{id} is already closed") });
        }
        sqlx::query("UPDATE therapy_sessions SET ended_at_ms = ? WHERE id = ? AND ended_at_ms IS NULL")
            .bind(unix_ms_now())
            .bind(id)
            .execute(&self.pool)
            .await?;
        self.session(id).await
    }

    pub async fn session(&self, id: i64) -> Result<TherapySession> {
        sqlx::query_as(sqlx::AssertSqlSafe(format!("{SESSION_SELECT} WHERE s.id = ?")))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| StoreError::NotFound(format!("no session #{id}")))
    }

    /// The open session, if one is.
    pub async fn current_session(&self) -> Result<Option<TherapySession>> {
        Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!("{SESSION_SELECT} WHERE s.ended_at_ms IS NULL")))
            .fetch_optional(&self.pool)
            .await?)
    }

    /// The newest `limit` sessions, of one patient where given.
    pub async fn sessions(&self, patient_id: Option<i64>, limit: i64) -> Result<Vec<TherapySession>> {
        Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "{SESSION_SELECT} WHERE ?1 IS NULL OR s.patient_id = ?1 ORDER BY s.started_at_ms DESC, s.id DESC LIMIT ?2"
        )))
        .bind(patient_id)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?)
    }
}
