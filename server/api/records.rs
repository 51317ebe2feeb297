//! Patients, objects, trials, grasps and success rates: thin handlers over the store.

use super::access::AuditNote;
use super::{ApiJson, ApiPath, ApiQuery, ApiResult, AppError, AppState};
use crate::store::{Grasp, GraspEvent, NewObject, NewPatient, NewTrial, Object, ObjectStats, Patient, Trial};
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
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

pub async fn add_trial(
    State(s): State<AppState>,
    ApiJson(t): ApiJson<NewTrial>,
) -> ApiResult<(StatusCode, Json<Trial>)> {
    Ok((StatusCode::CREATED, Json(s.store.add_trial(&t).await?)))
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

pub async fn object_stats(State(s): State<AppState>) -> ApiResult<Json<Vec<ObjectStats>>> {
    Ok(Json(s.store.object_stats().await?))
}
