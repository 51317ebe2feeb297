//! Patients, objects, therapy sessions, trials, grasps, success rates and CSV exports: thin
//! handlers over the store.

use super::access::{AuditNote, Caller};
use super::{ApiJson, ApiPath, ApiQuery, ApiResult, AppError, AppState};
use crate::store::{
    Grasp, GraspEvent, NewObject, NewPatient, NewSession, NewTrial, Object, ObjectStats, Patient, StatsFilter,
    TherapySession, Trial,
};
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Extension;
use axum::Json;
use serde::{Deserialize, Serialize};

/// A grasp's id in the path.
#[derive(Deserialize)]
pub struct GraspId {
    id: i64,
}

#[derive(Deserialize)]
pub struct Limit {
    limit: Option<i64>,
}

impl Limit {
    fn get(&self) -> ApiResult<i64> {
        match self.limit {
            None => Ok(100),
            Some(n) if (1..=10_000).contains(&n) => Ok(n),
            Some(n) => Err(AppError::invalid("limit", format!("limit must be between 1 and 10000, got {n}"))),
        }
    }
}

pub async fn objects(State(s): State<AppState>) -> ApiResult<Json<Vec<Object>>> {
    Ok(Json(s.store.objects().await?))
}

pub async fn add_object(
    State(s): State<AppState>,
    ApiJson(o): ApiJson<NewObject>,
) -> ApiResult<(StatusCode, Json<Object>)> {
    Ok((StatusCode::CREATED, Json(s.store.add_object(&o).await?)))
}

/// Adds the paper's nine objects that are missing; answers with those added.
pub async fn add_paper_objects(State(s): State<AppState>) -> ApiResult<(StatusCode, Json<Vec<Object>>)> {
    Ok((StatusCode::CREATED, Json(s.store.add_paper_objects().await?)))
}

/// An audited read: the patient registry.
pub async fn patients(State(s): State<AppState>) -> ApiResult<Response> {
    let patients = s.store.patients().await?;
    let note = AuditNote::read(format!("read {} patient record(s)", patients.len()));
    Ok(with_note(Json(patients), note))
}

pub async fn add_patient(
    State(s): State<AppState>,
    ApiJson(p): ApiJson<NewPatient>,
) -> ApiResult<(StatusCode, Json<Patient>)> {
    Ok((StatusCode::CREATED, Json(s.store.add_patient(&p).await?)))
}

/// An audited read: trials name their patients.
pub async fn trials(State(s): State<AppState>, ApiQuery(l): ApiQuery<Limit>) -> ApiResult<Response> {
    let trials = s.store.trials(l.get()?).await?;
    let note = AuditNote::read(format!("read {} trial(s)", trials.len()));
    Ok(with_note(Json(trials), note))
}

fn with_note(body: impl IntoResponse, note: AuditNote) -> Response {
    let mut r = body.into_response();
    r.extensions_mut().insert(note);
    r
}

/// Logs a trial; the caller is who logged it.
pub async fn add_trial(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
    ApiJson(t): ApiJson<NewTrial>,
) -> ApiResult<(StatusCode, Json<Trial>)> {
    Ok((StatusCode::CREATED, Json(s.store.add_trial(&t, &p.label()).await?)))
}

/// A session's id in the path.
#[derive(Deserialize)]
pub struct SessionId {
    id: i64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionQuery {
    patient_id: Option<i64>,
    limit: Option<i64>,
}

/// An audited read: sessions name their patients.
pub async fn sessions(State(s): State<AppState>, ApiQuery(q): ApiQuery<SessionQuery>) -> ApiResult<Response> {
    let limit = Limit { limit: q.limit }.get()?;
    let sessions = s.store.sessions(q.patient_id, limit).await?;
    let note = AuditNote::read(format!("read {} therapy session(s)", sessions.len()));
    Ok(with_note(Json(sessions), note))
}

/// The open session, or null.
pub async fn current_session(State(s): State<AppState>) -> ApiResult<Json<Option<TherapySession>>> {
    Ok(Json(s.store.current_session().await?))
}

pub async fn session(State(s): State<AppState>, ApiPath(SessionId { id }): ApiPath<SessionId>) -> ApiResult<Response> {
    let session = s.store.session(id).await?;
    let note = AuditNote::read(format!("read therapy session #{id}"));
    Ok(with_note(Json(session), note))
}

/// Opens a session for a patient; the caller is its therapist.
pub async fn open_session(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
    ApiJson(new): ApiJson<NewSession>,
) -> ApiResult<(StatusCode, Json<TherapySession>)> {
    Ok((StatusCode::CREATED, Json(s.store.open_session(&new, &p.label()).await?)))
}

pub async fn close_session(
    State(s): State<AppState>,
    ApiPath(SessionId { id }): ApiPath<SessionId>,
) -> ApiResult<Json<TherapySession>> {
    Ok(Json(s.store.close_session(id).await?))
}

/// A CSV download, audited as a read of patient records.
fn csv(name: &str, (body, rows): (String, usize)) -> Response {
    let note = AuditNote::read(format!("exported {rows} {name} as CSV"));
    let response = (
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (header::CONTENT_DISPOSITION, format!("attachment; filename=\"sixthfinger-{name}.csv\"")),
        ],
        body,
    );
    with_note(response, note)
}

pub async fn trials_csv(State(s): State<AppState>) -> ApiResult<Response> {
    Ok(csv("trials", s.store.trials_csv().await?))
}

pub async fn grasps_csv(State(s): State<AppState>) -> ApiResult<Response> {
    Ok(csv("grasps", s.store.grasps_csv().await?))
}

pub async fn grasps(State(s): State<AppState>, ApiQuery(l): ApiQuery<Limit>) -> ApiResult<Json<Vec<Grasp>>> {
    Ok(Json(s.store.grasps(l.get()?).await?))
}

#[derive(Serialize)]
pub struct GraspDetail {
    #[serde(flatten)]
    grasp: Grasp,
    events: Vec<GraspEvent>,
}

pub async fn grasp(
    State(s): State<AppState>,
    ApiPath(GraspId { id }): ApiPath<GraspId>,
) -> ApiResult<Json<GraspDetail>> {
    let grasp = s.store.grasp(id).await?;
    let events = s.store.grasp_events(id).await?;
    Ok(Json(GraspDetail { grasp, events }))
}

#[derive(Serialize)]
pub struct RecordingInfo {
    /// The recording's folder name in the recordings folder (`grasp-000012`, or with
    /// `.partial` while or where it was cut short); the server's own paths stay on the server.
    id: String,
    /// Bytes of the recording on the disk.
    size_bytes: u64,
    /// False while the grasp is still being recorded.
    complete: bool,
    meta: crate::sensor::recording::Meta,
}

/// Where a grasp's tactile recording is, and what it holds.
pub async fn grasp_recording(
    State(s): State<AppState>,
    ApiPath(GraspId { id }): ApiPath<GraspId>,
) -> ApiResult<Json<RecordingInfo>> {
    s.store.grasp(id).await?;
    let Some(root) = &s.recordings else {
        return Err(AppError::not_found("recording is off on this installation ([recording] enabled = false)"));
    };
    let dir = crate::control::trial_recording::grasp_dir(root, id);
    let found = tokio::task::spawn_blocking(move || {
        let (dir, complete, meta) = crate::sensor::recording::locate(&dir)?;
        Some((crate::control::trial_recording::folder_size(&dir), dir, complete, meta))
    })
    .await
    .map_err(|e| {
        AppError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", format!("looking for the recording: {e}"))
    })?;
    let (size_bytes, dir, complete, meta) = found.ok_or_else(|| {
        AppError::not_found(format!("grasp {id} has no recording (it was made while recording was off, or deleted)"))
    })?;
    let id = dir.file_name().unwrap_or_default().to_string_lossy().into_owned();
    Ok(Json(RecordingInfo { id, size_bytes, complete, meta }))
}

/// `?patient_id=N&object_id=N&from=YYYY-MM-DD&to=YYYY-MM-DD`: which trials a rate counts (the
/// dates are UTC days, both included).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatsQuery {
    patient_id: Option<i64>,
    object_id: Option<i64>,
    from: Option<String>,
    to: Option<String>,
}

impl StatsQuery {
    fn filter(&self) -> ApiResult<StatsFilter> {
        let day = |field: &'static str, v: &Option<String>, next: bool| -> ApiResult<Option<i64>> {
            let Some(v) = v else { return Ok(None) };
            let ms = day_start_ms(v).ok_or_else(|| {
                AppError::invalid(field, format!("`{v}` is no date: give it as YYYY-MM-DD, e.g. 2026-12-25"))
            })?;
            Ok(Some(if next { ms + 86_400_000 } else { ms }))
        };
        let filter = StatsFilter {
            patient_id: self.patient_id,
            object_id: self.object_id,
            from_ms: day("from", &self.from, false)?,
            to_ms: day("to", &self.to, true)?,
        };
        if let (Some(a), Some(b)) = (filter.from_ms, filter.to_ms) {
            if a >= b {
                return Err(AppError::invalid("to", "`to` is before `from`"));
            }
        }
        Ok(filter)
    }
}

/// The start of the UTC day `YYYY-MM-DD`, Unix milliseconds.
fn day_start_ms(v: &str) -> Option<i64> {
    let mut parts = v.split('-');
    let (y, m, d) = (parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some() || y.len() != 4 || m.len() != 2 || d.len() != 2 {
        return None;
    }
    let month = time::Month::try_from(m.parse::<u8>().ok()?).ok()?;
    let date = time::Date::from_calendar_date(y.parse().ok()?, month, d.parse().ok()?).ok()?;
    Some(date.midnight().assume_utc().unix_timestamp() * 1000)
}

/// Success per object, with intervals.
pub async fn object_stats(
    State(s): State<AppState>,
    ApiQuery(q): ApiQuery<StatsQuery>,
) -> ApiResult<Json<Vec<ObjectStats>>> {
    Ok(Json(s.store.object_stats(&q.filter()?).await?))
}

/// Success per patient, with intervals: an audited read (it names patients).
pub async fn patient_stats(State(s): State<AppState>, ApiQuery(q): ApiQuery<StatsQuery>) -> ApiResult<Response> {
    let rows = s.store.patient_stats(&q.filter()?).await?;
    let note = AuditNote::read(format!("read the success rates of {} patient(s)", rows.len()));
    Ok(with_note(Json(rows), note))
}

/// Success per therapy session, oldest first: with `patient_id`, that patient's trend.
pub async fn session_stats(State(s): State<AppState>, ApiQuery(q): ApiQuery<StatsQuery>) -> ApiResult<Response> {
    let rows = s.store.session_stats(&q.filter()?).await?;
    let note = AuditNote::read(format!("read the success rates of {} session(s)", rows.len()));
    Ok(with_note(Json(rows), note))
}
