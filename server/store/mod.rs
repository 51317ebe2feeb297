//! Persistence: SQLite through sqlx, schema in `migrations/`. Queries are checked at run time, so
//! building needs no database.

pub mod export;
pub mod recorder;
mod sessions;
pub mod text;
mod trials;

pub use sessions::{NewSession, Side, TherapySession};
pub use trials::{GroupStats, NewTrial, ObjectStats, Outcome, StatsFilter, Trial};

use crate::domain::settings::GraspSettings;
use crate::domain::trial::{EventKind, Record};
use crate::provenance::ModelFile;
use crate::units::unix_ms_now;
use serde::{Deserialize, Serialize};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};
use std::path::Path;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{0}")]
    NotFound(String),
    /// The request clashes with what is stored; `field` is the value to change.
    #[error("{message}")]
    Conflict { field: &'static str, message: String },
    #[error("{field}: {message}")]
    Invalid { field: &'static str, message: String },
    #[error("database error: {0}")]
    Db(#[from] sqlx::Error),
    #[error("database migration failed: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
}

pub type Result<T> = std::result::Result<T, StoreError>;

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct Patient {
    pub id: i64,
    pub code: String,
    pub notes: String,
    pub created_at_ms: i64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewPatient {
    pub code: String,
    #[serde(default)]
    pub notes: String,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct Object {
    pub id: i64,
    pub name: String,
    pub mass_g: Option<f64>,
    pub notes: String,
    /// What kind of object ("fruit", "container", …; empty when not given).
    pub category: String,
    /// Its id in the YCB object set, where it has one (e.g. `011_banana`).
    pub ycb_id: Option<String>,
    pub created_at_ms: i64,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewObject {
    pub name: String,
    #[serde(default)]
    pub mass_g: Option<f64>,
    #[serde(default)]
    pub notes: String,
    #[serde(default)]
    pub category: String,
    #[serde(default)]
    pub ycb_id: Option<String>,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct Grasp {
    pub id: i64,
    pub object_id: Option<i64>,
    pub patient_id: Option<i64>,
    /// The therapy session open when it started, if one was (and it was the session's patient).
    pub session_id: Option<i64>,
    pub started_at_ms: i64,
    pub ended_at_ms: Option<i64>,
    /// `released`, `no_contact`, `contact_lost`, `estop`, `fault`, `aborted`; null while running.
    pub end_reason: Option<String>,
    pub peak_current_ma: Option<i64>,
    pub slip_count: Option<i64>,
    pub trial_id: Option<i64>,
    /// The detector set that judged the grasp, and its model files by SHA-256 (null for grasps
    /// recorded before these were kept).
    pub detectors: Option<String>,
    pub models: Option<sqlx::types::Json<Vec<ModelFile>>>,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct GraspEvent {
    pub at_ms: i64,
    pub kind: String,
    pub message: String,
    pub current_ma: Option<i64>,
}

/// The paper's nine objects: name, category, YCB id.
pub const PAPER_OBJECTS: [(&str, &str, Option<&str>); 9] = [
    ("apple", "fruit", Some("013_apple")),
    ("paper cup", "container", None),
    ("capsicum", "vegetable", None),
    ("orange", "fruit", Some("017_orange")),
    ("tomato", "vegetable", None),
    ("plastic bottle", "container", None),
    ("gelatin box", "box", Some("009_gelatin_box")),
    ("bread", "food", None),
    ("jam jar", "container", None),
];

const GRASP_SELECT: &str =
    "SELECT g.id, g.object_id, g.patient_id, g.session_id, g.started_at_ms, g.ended_at_ms, g.end_reason, \
     g.peak_current_ma, g.slip_count, t.id AS trial_id, g.detectors, g.models_json AS models \
     FROM grasps g LEFT JOIN trials t ON t.grasp_id = g.id";

#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
    patient_codes: std::sync::Arc<(regex::Regex, String)>,
}

impl Store {
    /// Opens (creating if needed) the database at `path` and brings its schema up to date.
    /// Grasps left unfinished by a crash are marked `aborted`.
    pub async fn open(path: &Path) -> Result<Store> {
        let store = Store::attach(path).await?;
        let aborted = store.abort_unfinished().await?;
        if aborted > 0 {
            tracing::warn!("{aborted} grasp(s) were still running when the service last stopped; marked aborted");
        }
        Ok(store)
    }

    /// Opens the database beside a service that may be running on it (the `user` and `token`
    /// commands): the schema is brought up to date, and nothing else is touched.
    pub async fn attach(path: &Path) -> Result<Store> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| {
                StoreError::Db(sqlx::Error::Configuration(
                    format!("cannot create the data folder {}: {e}", dir.display()).into(),
                ))
            })?;
        }
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(5));
        let pool = SqlitePoolOptions::new().max_connections(4).connect_with(options).await?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        let codes = text::Config::default();
        let pattern = codes.patient_codes().expect("the default pattern compiles");
        Ok(Store { pool, patient_codes: std::sync::Arc::new((pattern, codes.patient_code_pattern)) })
    }

    /// The same store, accepting the records `config` allows (already validated).
    pub fn with(mut self, config: &text::Config) -> Store {
        if let Ok(pattern) = config.patient_codes() {
            self.patient_codes = std::sync::Arc::new((pattern, config.patient_code_pattern.clone()));
        }
        self
    }

    /// The database's pool, for the parts that keep their own tables in it (the accounts).
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    async fn abort_unfinished(&self) -> Result<u64> {
        let r = sqlx::query(
            "UPDATE grasps SET ended_at_ms = started_at_ms, end_reason = 'aborted' WHERE ended_at_ms IS NULL",
        )
        .execute(&self.pool)
        .await?;
        Ok(r.rows_affected())
    }

    /// One past the largest grasp id.
    pub async fn next_grasp_id(&self) -> Result<i64> {
        let (max,): (Option<i64>,) = sqlx::query_as("SELECT MAX(id) FROM grasps").fetch_one(&self.pool).await?;
        Ok(max.unwrap_or(0) + 1)
    }

    pub async fn load_settings(&self) -> Result<Option<GraspSettings>> {
        let row: Option<(String,)> =
            sqlx::query_as("SELECT json FROM settings WHERE id = 1").fetch_optional(&self.pool).await?;
        Ok(row.and_then(|(json,)| match serde_json::from_str(&json) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::warn!("stored settings are unreadable ({e}); using the config's");
                None
            }
        }))
    }

    pub async fn save_settings(&self, s: &GraspSettings) -> Result<()> {
        let json = serde_json::to_string(s).expect("settings serialise");
        sqlx::query("INSERT INTO settings (id, json, updated_at_ms) VALUES (1, ?, ?) ON CONFLICT(id) DO UPDATE SET json = excluded.json, updated_at_ms = excluded.updated_at_ms")
            .bind(json)
            .bind(unix_ms_now())
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    pub async fn patients(&self) -> Result<Vec<Patient>> {
        Ok(sqlx::query_as("SELECT id, code, notes, created_at_ms FROM patients ORDER BY code")
            .fetch_all(&self.pool)
            .await?)
    }

    pub async fn add_patient(&self, p: &NewPatient) -> Result<Patient> {
        let (pattern, written) = &*self.patient_codes;
        let code = text::patient_code(&p.code, pattern, written)?;
        let notes = text::notes("notes", &p.notes)?;
        let r = sqlx::query_as("INSERT INTO patients (code, notes, created_at_ms) VALUES (?, ?, ?) RETURNING id, code, notes, created_at_ms")
            .bind(&code)
            .bind(notes)
            .bind(unix_ms_now())
            .fetch_one(&self.pool)
            .await;
        unique(r, "code", || format!("a patient with code `{code}` already exists"))
    }

    pub async fn objects(&self) -> Result<Vec<Object>> {
        Ok(sqlx::query_as("SELECT id, name, mass_g, notes, category, ycb_id, created_at_ms FROM objects ORDER BY name")
            .fetch_all(&self.pool)
            .await?)
    }

    /// Adds the nine objects of the paper's experiment that are not in the
    /// registry yet, with their category and YCB id where the YCB set has one; returns those added.
    pub async fn add_paper_objects(&self) -> Result<Vec<Object>> {
        let have: Vec<(String,)> = sqlx::query_as("SELECT name FROM objects").fetch_all(&self.pool).await?;
        let mut added = Vec::new();
        for (name, category, ycb_id) in PAPER_OBJECTS {
            if have.iter().any(|(n,)| n.eq_ignore_ascii_case(name)) {
                continue;
            }
            let new = NewObject {
                name: name.into(),
                category: category.into(),
                ycb_id: ycb_id.map(String::from),
                ..Default::default()
            };
            added.push(self.add_object(&new).await?);
        }
        Ok(added)
    }

    pub async fn add_object(&self, o: &NewObject) -> Result<Object> {
        let name = text::name("name", &o.name, 100)?;
        let notes = text::notes("notes", &o.notes)?;
        if let Some(m) = o.mass_g {
            if !(m > 0.0 && m <= 10_000.0) {
                return Err(StoreError::Invalid {
                    field: "mass_g",
                    message: format!("must be between 0 and 10000 g, got {m}"),
                });
            }
        }
        let category = match o.category.trim() {
            "" => String::new(),
            c => text::name("category", c, 40)?,
        };
        let ycb_id = o.ycb_id.as_deref().map(|y| text::name("ycb_id", y, 40)).transpose()?;
        let r = sqlx::query_as(
            "INSERT INTO objects (name, mass_g, notes, category, ycb_id, created_at_ms) VALUES (?, ?, ?, ?, ?, ?) \
             RETURNING id, name, mass_g, notes, category, ycb_id, created_at_ms",
        )
        .bind(&name)
        .bind(o.mass_g)
        .bind(notes)
        .bind(category)
        .bind(ycb_id)
        .bind(unix_ms_now())
        .fetch_one(&self.pool)
        .await;
        unique(r, "name", || format!("an object named `{name}` already exists"))
    }

    pub async fn grasps(&self, limit: i64) -> Result<Vec<Grasp>> {
        Ok(sqlx::query_as(sqlx::AssertSqlSafe(format!("{GRASP_SELECT} ORDER BY g.id DESC LIMIT ?")))
            .bind(limit)
            .fetch_all(&self.pool)
            .await?)
    }

    pub async fn grasp(&self, id: i64) -> Result<Grasp> {
        sqlx::query_as(sqlx::AssertSqlSafe(format!("{GRASP_SELECT} WHERE g.id = ?")))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| StoreError::NotFound(format!("no grasp #{id}")))
    }

    pub async fn grasp_events(&self, id: i64) -> Result<Vec<GraspEvent>> {
        self.grasp(id).await?;
        Ok(sqlx::query_as("SELECT at_ms, kind, message, current_ma FROM grasp_events WHERE grasp_id = ? ORDER BY id")
            .bind(id)
            .fetch_all(&self.pool)
            .await?)
    }

    /// Persists one record from the control thread.
    pub async fn apply(&self, record: &Record) -> Result<()> {
        match record {
            Record::GraspStarted { id, at_ms, object_id, patient_id, settings, detectors } => {
                // The open session takes the grasp when it names no patient or the session's.
                sqlx::query(
                    "WITH open AS (SELECT id, patient_id FROM therapy_sessions WHERE ended_at_ms IS NULL \
                         AND (?3 IS NULL OR patient_id = ?3)) \
                     INSERT INTO grasps (id, object_id, patient_id, session_id, started_at_ms, settings_json, detectors, models_json) \
                     VALUES (?1, ?2, COALESCE(?3, (SELECT patient_id FROM open)), (SELECT id FROM open), ?4, ?5, ?6, ?7)",
                )
                .bind(id)
                .bind(object_id)
                .bind(patient_id)
                .bind(at_ms)
                .bind(serde_json::to_string(settings).expect("settings serialise"))
                .bind((!detectors.set.is_empty()).then_some(&detectors.set))
                .bind(sqlx::types::Json(&detectors.models))
                .execute(&self.pool)
                .await?;
            }
            Record::Event { grasp_id, at_ms, kind, message, current } => {
                sqlx::query(
                    "INSERT INTO grasp_events (grasp_id, at_ms, kind, message, current_ma) VALUES (?, ?, ?, ?, ?)",
                )
                .bind(grasp_id)
                .bind(at_ms)
                .bind(event_kind(*kind))
                .bind(message)
                .bind(current.map(|c| c.0))
                .execute(&self.pool)
                .await?;
            }
            Record::GraspEnded { id, at_ms, reason, peak_current, slip_count } => {
                sqlx::query("UPDATE grasps SET ended_at_ms = ?, end_reason = ?, peak_current_ma = ?, slip_count = ? WHERE id = ?")
                    .bind(at_ms)
                    .bind(reason.as_str())
                    .bind(peak_current.0)
                    .bind(*slip_count as i64)
                    .bind(id)
                    .execute(&self.pool)
                    .await?;
            }
        }
        Ok(())
    }
}

fn event_kind(kind: EventKind) -> &'static str {
    match kind {
        EventKind::State => "state",
        EventKind::Touch => "touch",
        EventKind::Slip => "slip",
        EventKind::ForceStep => "force_step",
        EventKind::Fault => "fault",
        EventKind::GraspSaved => "grasp_saved",
        EventKind::Info => "info",
        EventKind::Alarm => "alarm",
    }
}

/// Turns a UNIQUE violation of `field` into a conflict with a message for the user.
pub(crate) fn unique<T>(
    r: std::result::Result<T, sqlx::Error>,
    field: &'static str,
    message: impl FnOnce() -> String,
) -> Result<T> {
    match r {
        Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
            Err(StoreError::Conflict { field, message: message() })
        }
        other => Ok(other?),
    }
}
