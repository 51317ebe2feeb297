//! The therapist's trials: the outcome logged for a finished grasp, and the success per object.

use super::{text, unique, Result, Store, StoreError};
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
    pub attempts: i64,
    pub successes: i64,
    pub failures: i64,
    /// successes / attempts; null before the first trial.
    pub success_rate: Option<f64>,
}

const TRIAL_SELECT: &str =
    "SELECT t.id, t.grasp_id, t.object_id, o.name AS object_name, t.patient_id, p.code AS patient_code, \
     t.outcome, t.notes, g.started_at_ms, g.ended_at_ms, g.ended_at_ms - g.started_at_ms AS duration_ms, g.end_reason, \
     g.peak_current_ma, g.slip_count, t.created_at_ms, g.detectors, g.models_json AS models \
     FROM trials t JOIN grasps g ON g.id = t.grasp_id JOIN objects o ON o.id = t.object_id \
     LEFT JOIN patients p ON p.id = t.patient_id";

impl Store {
    /// Logs the therapist's outcome for a finished grasp, filling timing, peak current and slip
    /// count from the grasp itself.
    pub async fn add_trial(&self, t: &NewTrial) -> Result<Trial> {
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
            "INSERT INTO trials (grasp_id, object_id, patient_id, outcome, notes, created_at_ms) VALUES (?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(grasp.id)
        .bind(object_id)
        .bind(patient_id)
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

    /// Attempts and successes per object, objects without trials included.
    pub async fn object_stats(&self) -> Result<Vec<ObjectStats>> {
        Ok(sqlx::query_as(
            "SELECT o.id AS object_id, o.name, COUNT(t.id) AS attempts, \
             COALESCE(SUM(t.outcome = 'success'), 0) AS successes, COALESCE(SUM(t.outcome = 'failure'), 0) AS failures, \
             CASE WHEN COUNT(t.id) = 0 THEN NULL ELSE CAST(SUM(t.outcome = 'success') AS REAL) / COUNT(t.id) END AS success_rate \
             FROM objects o LEFT JOIN trials t ON t.object_id = o.id GROUP BY o.id ORDER BY o.name",
        )
        .fetch_all(&self.pool)
        .await?)
    }
}
