//! The therapist's trials: the outcome logged for a finished grasp, and the success per object.

use super::{text, unique, Result, Store, StoreError};
use crate::domain::rate::Rate;
use crate::provenance::ModelFile;
use crate::units::unix_ms_now;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Success,
    Failure,
}

impl Outcome {
    fn as_str(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Failure => "failure",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewTrial {
    /// The grasp judged; absent means the latest finished grasp without a trial.
    #[serde(default)]
    pub grasp_id: Option<i64>,
    /// Absent means the object the grasp was started with.
    #[serde(default)]
    pub object_id: Option<i64>,
    #[serde(default)]
    pub patient_id: Option<i64>,
    pub outcome: Outcome,
    #[serde(default)]
    pub notes: String,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct Trial {
    pub id: i64,
    pub grasp_id: i64,
    pub object_id: i64,
    pub object_name: String,
    pub patient_id: Option<i64>,
    pub patient_code: Option<String>,
    /// The therapy session its grasp belonged to, if any.
    pub session_id: Option<i64>,
    /// The account that logged it (null for trials logged before accounts were named).
    pub logged_by: Option<String>,
    pub outcome: String,
    pub notes: String,
    pub started_at_ms: i64,
    pub ended_at_ms: i64,
    pub duration_ms: i64,
    pub end_reason: String,
    pub peak_current_ma: i64,
    pub slip_count: i64,
    pub created_at_ms: i64,
    /// As [`Grasp::detectors`] and [`Grasp::models`]: which models judged the grasp.
    pub detectors: Option<String>,
    pub models: Option<sqlx::types::Json<Vec<ModelFile>>>,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct ObjectStats {
    pub object_id: i64,
    pub name: String,
    pub category: String,
    /// Attempts, successes, failures, the rate and its 95 % Wilson interval (`ci_low`,
    /// `ci_high`); the rate and interval are null before the first trial.
    #[serde(flatten)]
    #[sqlx(flatten)]
    pub rate: Rate,
}

/// Which trials a success rate counts: one patient's, one object's, those whose grasp started
/// within `from_ms..to_ms`; each bound absent lets all through.
#[derive(Debug, Clone, Copy, Default)]
pub struct StatsFilter {
    pub patient_id: Option<i64>,
    pub object_id: Option<i64>,
    pub from_ms: Option<i64>,
    pub to_ms: Option<i64>,
}

/// The filter as SQL over `t` (trials) and `g` (their grasps), its four parameters in
/// [`StatsFilter`]'s order.
const FILTERED: &str = "(?1 IS NULL OR t.patient_id = ?1) AND (?2 IS NULL OR t.object_id = ?2) \
     AND (?3 IS NULL OR g.started_at_ms >= ?3) AND (?4 IS NULL OR g.started_at_ms < ?4)";

/// A rate read from a row's `attempts` and `successes` columns.
impl<'r> sqlx::FromRow<'r, sqlx::sqlite::SqliteRow> for Rate {
    fn from_row(row: &'r sqlx::sqlite::SqliteRow) -> std::result::Result<Rate, sqlx::Error> {
        use sqlx::Row;
        Ok(Rate::of(row.try_get("successes")?, row.try_get("attempts")?))
    }
}

/// A success rate of a group of trials: a patient's or a session's.
#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct GroupStats {
    /// The patient's or the session's id.
    pub id: i64,
    /// The patient's code.
    pub label: String,
    /// When the session started (sessions only).
    pub started_at_ms: Option<i64>,
    #[serde(flatten)]
    #[sqlx(flatten)]
    pub rate: Rate,
}

const TRIAL_SELECT: &str =
    "SELECT t.id, t.grasp_id, t.object_id, o.name AS object_name, t.patient_id, p.code AS patient_code, \
     t.session_id, t.logged_by, t.outcome, t.notes, g.started_at_ms, g.ended_at_ms, g.ended_at_ms - g.started_at_ms AS duration_ms, g.end_reason, \
     g.peak_current_ma, g.slip_count, t.created_at_ms, g.detectors, g.models_json AS models \
     FROM trials t JOIN grasps g ON g.id = t.grasp_id JOIN objects o ON o.id = t.object_id \
     LEFT JOIN patients p ON p.id = t.patient_id";

impl Store {
    /// Logs the therapist's outcome for a finished grasp, filling timing, peak current and slip
    /// count from the grasp itself.
    /// Logs the outcome `t`, by the account `logged_by`; the trial joins its grasp's session.
    pub async fn add_trial(&self, t: &NewTrial, logged_by: &str) -> Result<Trial> {
        let grasp = match t.grasp_id {
            Some(id) => self.grasp(id).await?,
            None => {
                let id: Option<(i64,)> = sqlx::query_as(
                    "SELECT g.id FROM grasps g LEFT JOIN trials t ON t.grasp_id = g.id \
                     WHERE g.ended_at_ms IS NOT NULL AND g.end_reason != 'aborted' AND t.id IS NULL \
                     ORDER BY g.id DESC LIMIT 1",
                )
                .fetch_optional(&self.pool)
                .await?;
                let (id,) = id.ok_or_else(|| StoreError::Conflict {
                    field: "grasp_id",
                    message: "no finished grasp is waiting for an outcome: run and release a grasp first, or name \
                                  grasp_id"
                        .into(),
                })?;
                self.grasp(id).await?
            }
        };
        if grasp.ended_at_ms.is_none() {
            return Err(StoreError::Conflict {
                field: "grasp_id",
                message: format!("grasp #{} is still running: release it before logging its outcome", grasp.id),
            });
        }
        if grasp.end_reason.as_deref() == Some("aborted") {
            return Err(StoreError::Conflict {
                field: "grasp_id",
                message: format!(
                    "grasp #{} was cut short when the service stopped (aborted): how it went is unknown, so it \
                     cannot be judged",
                    grasp.id
                ),
            });
        }
        if let Some(trial) = grasp.trial_id {
            return Err(StoreError::Conflict {
                field: "grasp_id",
                message: format!("grasp #{} already has trial #{trial}", grasp.id),
            });
        }
        let object_id = t.object_id.or(grasp.object_id).ok_or(StoreError::Invalid {
            field: "object_id",
            message: format!("grasp #{} was started without an object: name the object", grasp.id),
        })?;
        let objects: Option<(i64,)> =
            sqlx::query_as("SELECT id FROM objects WHERE id = ?").bind(object_id).fetch_optional(&self.pool).await?;
        if objects.is_none() {
            return Err(StoreError::Invalid { field: "object_id", message: format!("no object #{object_id}") });
        }
        let patient_id = t.patient_id.or(grasp.patient_id);
        if let Some(pid) = patient_id {
            let p: Option<(i64,)> =
                sqlx::query_as("SELECT id FROM patients WHERE id = ?").bind(pid).fetch_optional(&self.pool).await?;
            if p.is_none() {
                return Err(StoreError::Invalid { field: "patient_id", message: format!("no patient #{pid}") });
            }
        }
        let r = sqlx::query_as::<_, (i64,)>(
            "INSERT INTO trials (grasp_id, object_id, patient_id, session_id, logged_by, outcome, notes, created_at_ms) \
             VALUES (?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(grasp.id)
        .bind(object_id)
        .bind(patient_id)
        .bind(grasp.session_id)
        .bind(logged_by)
        .bind(t.outcome.as_str())
        .bind(text::notes("notes", &t.notes)?)
        .bind(unix_ms_now())
        .fetch_one(&self.pool)
        .await;
        let (id,) = unique(r, "grasp_id", || format!("grasp #{} already has a trial", grasp.id))?;
        self.trial(id).await
    }

    pub async fn trial(&self, id: i64) -> Result<Trial> {
        let sql = format!("{TRIAL_SELECT} WHERE t.id = ?");
        sqlx::query_as(sqlx::AssertSqlSafe(sql))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| StoreError::NotFound(format!("no trial #{id}")))
    }

    /// The newest trials first.
    pub async fn trials(&self, limit: i64) -> Result<Vec<Trial>> {
        let sql = format!("{TRIAL_SELECT} ORDER BY t.id DESC LIMIT ?");
        Ok(sqlx::query_as(sqlx::AssertSqlSafe(sql)).bind(limit).fetch_all(&self.pool).await?)
    }

    /// Attempts and successes per object with their interval, objects without trials included;
    /// only the trials `filter` lets through count.
    pub async fn object_stats(&self, filter: &StatsFilter) -> Result<Vec<ObjectStats>> {
        Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "SELECT o.id AS object_id, o.name, o.category, COUNT(t.id) AS attempts, \
             COALESCE(SUM(t.outcome = 'success'), 0) AS successes \
             FROM objects o LEFT JOIN (trials t JOIN grasps g ON g.id = t.grasp_id) ON t.object_id = o.id AND {FILTERED} \
             GROUP BY o.id ORDER BY o.name"
        )))
        .bind(filter.patient_id)
        .bind(filter.object_id)
        .bind(filter.from_ms)
        .bind(filter.to_ms)
        .fetch_all(&self.pool)
        .await?)
    }

    /// Attempts and successes per patient (patients with trials only) under `filter`.
    pub async fn patient_stats(&self, filter: &StatsFilter) -> Result<Vec<GroupStats>> {
        self.group_stats(
            "SELECT p.id, p.code AS label, NULL AS started_at_ms, COUNT(t.id) AS attempts, \
             COALESCE(SUM(t.outcome = 'success'), 0) AS successes \
             FROM trials t JOIN grasps g ON g.id = t.grasp_id JOIN patients p ON p.id = t.patient_id",
            "GROUP BY p.id ORDER BY p.code",
            filter,
        )
        .await
    }

    /// Attempts and successes per therapy session, oldest first (a patient's trend, with
    /// `patient_id`), under `filter`.
    pub async fn session_stats(&self, filter: &StatsFilter) -> Result<Vec<GroupStats>> {
        self.group_stats(
            "SELECT s.id, p.code AS label, s.started_at_ms, COUNT(t.id) AS attempts, \
             COALESCE(SUM(t.outcome = 'success'), 0) AS successes \
             FROM trials t JOIN grasps g ON g.id = t.grasp_id JOIN therapy_sessions s ON s.id = t.session_id \
             JOIN patients p ON p.id = s.patient_id",
            "GROUP BY s.id ORDER BY s.started_at_ms, s.id",
            filter,
        )
        .await
    }

    async fn group_stats(&self, select: &str, group: &str, filter: &StatsFilter) -> Result<Vec<GroupStats>> {
        Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!("{select} WHERE {FILTERED} {group}")))
            .bind(filter.patient_id)
            .bind(filter.object_id)
            .bind(filter.from_ms)
            .bind(filter.to_ms)
            .fetch_all(&self.pool)
            .await?)
    }
}
