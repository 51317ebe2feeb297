//! The HTTP side: REST under `/api/v1`, the WebSocket stream, and the dashboard pages.
//! Handlers observe the control thread through its telemetry and command it through its queue;
//! none of them touches hardware.

pub mod access;
mod accounts;
mod error;
pub mod guard;
mod pages;
mod records;
pub mod stream;

pub use error::{ApiBody, ApiJson, ApiPath, ApiQuery, ApiResult, AppError};

use crate::control::{Command, ControlHandle, Telemetry};
use crate::domain::settings::{GraspSettings, SettingsPatch};
use crate::sim::{self, Sim, SimCommand, SimFaults, SimStatus};
use crate::store::Store;
use crate::units::Milliamps;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::routing::{delete, get, post, put};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;
use tower_http::services::ServeDir;
use tower_http::set_header::SetResponseHeaderLayer;
use tower_http::trace::TraceLayer;

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    pub control: ControlHandle,
    pub store: Store,
    pub frames: stream::JpegFrames,
    pub hard_max_current: Milliamps,
    /// What viewers of the stream get, and how many there may be.
    pub stream: stream::Config,
    /// The simulated world's hooks, where the servo is simulated; `None` wherever a real MX-64
    /// moves, also with a simulated sensor.
    pub sim: Option<Sim>,
    /// Held while settings change, so that two edits cannot interleave. The settings in force
    /// are the control thread's, as its telemetry publishes them.
    pub settings_edit: Arc<tokio::sync::Mutex<()>>,
    /// Turns true when the service stops, so open streams close.
    pub shutdown: tokio::sync::watch::Receiver<bool>,
    /// Where grasp recordings go; `None` when recording is off.
    pub recordings: Option<PathBuf>,
    /// The names this service answers to (see [`guard`]).
    pub hosts: guard::Hosts,
    /// Accounts, sessions, the control lease (see [`access`]).
    pub access: access::Access,
    /// The request limits of `[http]`.
    pub limits: crate::http::Config,
    /// The simulator's patient's button; `None` on real hardware.
    pub button: Option<crate::sim::button::VirtualButtonHandle>,
    /// The detectors in force, their model files and any alarm about them.
    pub detectors: Arc<crate::perception::detector_set::Status>,
}

/// The whole application as a router, for a server or for in-process tests.
pub fn app(state: AppState, static_dir: PathBuf) -> Router {
    let timeout = std::time::Duration::from_millis(state.limits.request_timeout_ms as u64);
    let api = Router::new()
        .route("/session", get(accounts::session).post(accounts::sign_in).delete(accounts::sign_out))
        .route("/lease", get(accounts::get_lease).post(accounts::take_lease).delete(accounts::give_back_lease))
        .route("/users", get(accounts::users).post(accounts::add_user))
        .route("/users/{name}", delete(accounts::remove_user))
        .route("/users/{name}/password", put(accounts::set_password))
        .route("/tokens", get(accounts::tokens).post(accounts::add_token))
        .route("/tokens/{name}", delete(accounts::revoke_token))
        .route("/audit", get(accounts::audit))
        .route("/state", get(get_state))
        .route("/grasp/start", post(start_grasp))
        .route("/grasp/release", post(release))
        .route("/estop", post(estop))
        .route("/settings", get(get_settings).put(put_settings))
        .route("/objects", get(records::objects).post(records::add_object))
        .route("/objects/paper-set", post(records::add_paper_objects))
        .route("/patients", get(records::patients).post(records::add_patient))
        .route("/trials", get(records::trials).post(records::add_trial))
        .route("/trials.csv", get(records::trials_csv))
        .route("/sessions", get(records::sessions).post(records::open_session))
        .route("/sessions/current", get(records::current_session))
        .route("/sessions/{id}", get(records::session))
        .route("/sessions/{id}/close", post(records::close_session))
        .route("/grasps", get(records::grasps))
        .route("/grasps.csv", get(records::grasps_csv))
        .route("/grasps/{id}", get(records::grasp))
        .route("/grasps/{id}/recording", get(records::grasp_recording))
        .route("/stats/objects", get(records::object_stats))
        .route("/stats/patients", get(records::patient_stats))
        .route("/stats/sessions", get(records::session_stats))
        .route("/stream", get(stream::stream))
        .route("/sim", get(sim_status))
        .route("/sim/pour", post(sim_pour))
        .route("/sim/object", put(sim_object))
        .route("/sim/faults", put(sim_faults))
        .route("/sim/button", post(sim_button))
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), access::enforce))
        // Records (patients, trials, accounts, the audit log) stay out of browser and proxy caches.
        .layer(SetResponseHeaderLayer::overriding(header::CACHE_CONTROL, HeaderValue::from_static("no-store")))
        .layer(axum::extract::DefaultBodyLimit::max(state.limits.max_body_bytes as usize))
        .fallback(|| async { AppError::not_found("no such API endpoint: see README.md for the API") })
        .method_not_allowed_fallback(method_not_allowed);
    let signed_in_pages = Router::new()
        .route("/", get(pages::dashboard))
        .route("/stats", get(pages::stats))
        .route("/admin", get(pages::admin))
        .route("/audit", get(pages::audit))
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), pages::signed_in));
    Router::new()
        .merge(signed_in_pages)
        .route("/signin", get(pages::sign_in))
        .route("/first-run", get(pages::first_run))
        .nest("/api/v1", api)
        .nest_service(
            "/static",
            tower::ServiceBuilder::new()
                .layer(SetResponseHeaderLayer::overriding(header::CACHE_CONTROL, HeaderValue::from_static("no-cache")))
                .service(ServeDir::new(static_dir)),
        )
        .fallback(not_found)
        .layer(axum::middleware::from_fn(move |request, next| deadline(timeout, request, next)))
        .layer(axum::middleware::from_fn_with_state(
            guard::Guard::new(state.hosts.clone(), state.access.audit.clone()),
            guard::guard,
        ))
        // Under TLS browsers are told to come back over HTTPS only.
        .layer(tower::util::option_layer(state.access.secure_cookies.then(|| {
            SetResponseHeaderLayer::overriding(
                header::STRICT_TRANSPORT_SECURITY,
                HeaderValue::from_static("max-age=31536000"),
            )
        })))
        // The path only: a query string can carry a secret (the first-run link's token).
        .layer(TraceLayer::new_for_http().make_span_with(|r: &axum::http::Request<axum::body::Body>| {
            tracing::debug_span!("request", method = %r.method(), path = %r.uri().path())
        }))
        .with_state(state)
}

async fn method_not_allowed(
    method: axum::http::Method,
    axum::extract::OriginalUri(uri): axum::extract::OriginalUri,
) -> AppError {
    AppError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{} does not take {method}: see README.md for the API", uri.path()),
    )
}

/// Anything outside the API, the pages and the static files; JSON under `/api`, as the API's own.
async fn not_found(uri: axum::http::Uri) -> axum::response::Response {
    use axum::response::IntoResponse;
    if uri.path().starts_with("/api") {
        AppError::not_found(format!("no such API endpoint {}: the API is under /api/v1 (see README.md)", uri.path()))
            .into_response()
    } else {
        (StatusCode::NOT_FOUND, "not found").into_response()
    }
}

/// `GET /state`: the latest telemetry, and the detectors in force.
#[derive(Serialize)]
struct StateView {
    #[serde(flatten)]
    telemetry: Telemetry,
    detectors: Arc<crate::perception::detector_set::Status>,
}

async fn get_state(State(s): State<AppState>) -> Json<StateView> {
    let telemetry = s.control.telemetry.borrow().clone();
    Json(StateView { telemetry, detectors: s.detectors.clone() })
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct StartBody {
    #[serde(default)]
    object_id: Option<i64>,
    #[serde(default)]
    patient_id: Option<i64>,
}

/// Parses an optional JSON body: empty means the type's default.
pub(crate) fn optional_body<T: serde::de::DeserializeOwned + Default>(body: &Bytes) -> ApiResult<T> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(T::default());
    }
    json_body(body)
}

/// Parses a JSON body as the `Json` extractor would answer it: a body that is not JSON at all is
/// a bad request (400); JSON of the wrong shape is 422, with the field it names.
pub(crate) fn json_body<T: serde::de::DeserializeOwned>(body: &[u8]) -> ApiResult<T> {
    use serde_json::error::Category;
    serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_slice(body)).map_err(|e| {
        let status = match e.inner().classify() {
            Category::Data => StatusCode::UNPROCESSABLE_ENTITY,
            Category::Syntax | Category::Eof | Category::Io => StatusCode::BAD_REQUEST,
        };
        AppError::bad_body(status, e.to_string())
    })
}

async fn start_grasp(State(s): State<AppState>, ApiBody(body): ApiBody) -> ApiResult<axum::response::Response> {
    use axum::response::IntoResponse;
    let b: StartBody = optional_body(&body)?;
    if let Some(id) = b.object_id {
        if !s.store.objects().await?.iter().any(|o| o.id == id) {
            return Err(AppError::invalid(
                "object_id",
                format!("no object #{id}: add it first (POST /api/v1/objects)"),
            ));
        }
    }
    if let Some(id) = b.patient_id {
        if !s.store.patients().await?.iter().any(|p| p.id == id) {
            return Err(AppError::invalid(
                "patient_id",
                format!("no patient #{id}: add them first (POST /api/v1/patients)"),
            ));
        }
    }
    let (object_id, patient_id) = (b.object_id, b.patient_id);
    let id = s.control.request(|reply| Command::StartGrasp { object_id, patient_id, reply }).await?;
    let mut r = Json(serde_json::json!({"grasp_id": id})).into_response();
    r.extensions_mut().insert(access::AuditNote::detail(format!("grasp #{id}")));
    Ok(r)
}

async fn release(State(s): State<AppState>) -> ApiResult<axum::response::Response> {
    use axum::response::IntoResponse;
    let fault = s.control.telemetry.borrow().fault.clone();
    s.control.request(|reply| Command::Release { reply }).await?;
    let mut r = Json(serde_json::json!({"ok": true})).into_response();
    if let Some(fault) = fault {
        r.extensions_mut().insert(access::AuditNote::detail(format!("reset after: {fault}")));
    }
    Ok(r)
}

async fn estop(State(s): State<AppState>) -> ApiResult<Json<serde_json::Value>> {
    let ticks_waited = s.control.estop().await?;
    Ok(Json(serde_json::json!({"ok": true, "ticks_waited": ticks_waited})))
}

async fn get_settings(State(s): State<AppState>) -> Json<GraspSettings> {
    Json(s.control.telemetry.borrow().settings.clone())
}

async fn put_settings(
    State(s): State<AppState>,
    ApiJson(body): ApiJson<serde_json::Map<String, serde_json::Value>>,
) -> ApiResult<axum::response::Response> {
    use axum::response::IntoResponse;
    let patch = SettingsPatch::from_json(&body)?;
    let _editing = s.settings_edit.lock().await;
    let current = s.control.telemetry.borrow().settings.clone();
    let settings = current.patched(&patch);
    settings.validate(s.hard_max_current)?;
    // The thread publishes the new settings before it answers: a GET after this sees them.
    let apply = |settings: GraspSettings| s.control.request(|reply| Command::UpdateSettings { settings, reply });
    if settings.no_riskier_than(&current) {
        // A change that makes the finger safer must not wait on the disk: applied first.
        apply(settings.clone()).await?;
        s.store.save_settings(&settings).await.map_err(|e| {
            let mut e = AppError::from(e);
            e.message = format!("the new settings are in force, but {} (they are lost at a restart)", e.message);
            e
        })?;
    } else {
        // Saved first: a setting that lets the finger grip harder must survive a restart.
        s.store.save_settings(&settings).await?;
        apply(settings.clone()).await?;
    }
    let mut r = Json(&settings).into_response();
    r.extensions_mut().insert(access::AuditNote::detail(settings_changed(&current, &settings)));
    Ok(r)
}

/// What a settings change changed, for the audit log: `max_current_ma 1500 → 900, …`.
fn settings_changed(before: &GraspSettings, after: &GraspSettings) -> String {
    let (serde_json::Value::Object(b), serde_json::Value::Object(a)) =
        (serde_json::json!(before), serde_json::json!(after))
    else {
        return String::new();
    };
    let changed: Vec<String> =
        a.iter().filter(|(k, v)| b.get(*k) != Some(v)).map(|(k, v)| format!("{k} {} → {v}", b[k])).collect();
    if changed.is_empty() {
        "nothing changed".into()
    } else {
        changed.join(", ")
    }
}

/// The simulator, or the 404 that says this service runs on real hardware.
fn simulator(s: &AppState) -> ApiResult<&Sim> {
    s.sim.as_ref().ok_or_else(|| {
        AppError::new(
            StatusCode::NOT_FOUND,
            "not_simulated",
            "this service drives real hardware: the simulator's routes (/api/v1/sim/…), which fake the \
             object's load, slip and the patient's button, exist only with hardware.servo = \"sim\", where no \
             real finger moves",
        )
    })
}

async fn sim_status(State(s): State<AppState>) -> ApiResult<Json<SimStatus>> {
    Ok(Json(simulator(&s)?.status()))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PourBody {
    grams: f64,
}

/// Adds mass to the simulated object, as water poured into a held cup.
async fn sim_pour(State(s): State<AppState>, ApiJson(b): ApiJson<PourBody>) -> ApiResult<Json<SimStatus>> {
    let sim = simulator(&s)?;
    if !(b.grams.is_finite() && b.grams.abs() <= 2000.0) {
        return Err(AppError::invalid("grams", format!("grams must be between -2000 and 2000, got {}", b.grams)));
    }
    let mass = sim.status().object_mass_g;
    if mass + b.grams < 1.0 {
        return Err(AppError::invalid("grams", format!("the object weighs {mass} g: cannot remove {} g", -b.grams)));
    }
    Ok(Json(sim.apply(&SimCommand::Pour { grams: b.grams })))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectBody {
    mass_g: f64,
    friction: f64,
}

async fn sim_object(State(s): State<AppState>, ApiJson(b): ApiJson<ObjectBody>) -> ApiResult<Json<SimStatus>> {
    let sim = simulator(&s)?;
    sim::check_mass("mass_g", b.mass_g)?;
    sim::check_friction("friction", b.friction)?;
    Ok(Json(sim.apply(&SimCommand::SetObject { mass_g: b.mass_g, friction: b.friction })))
}

async fn sim_faults(State(s): State<AppState>, ApiJson(f): ApiJson<SimFaults>) -> ApiResult<Json<SimStatus>> {
    let sim = simulator(&s)?;
    if let Some(button) = &s.button {
        button.plug(!f.button_unplugged);
    }
    Ok(Json(sim.apply(&SimCommand::SetFaults(f))))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ButtonBody {
    /// The virtual button goes down (`true`) or comes back up.
    pressed: bool,
}

/// The virtual patient's button: down, then up, is a press; held, a long press. What a press
/// does is the control thread's, as for a real button (see `crate::trigger`).
async fn sim_button(State(s): State<AppState>, ApiJson(b): ApiJson<ButtonBody>) -> ApiResult<Json<serde_json::Value>> {
    simulator(&s)?;
    let button = s.button.as_ref().ok_or_else(|| AppError::not_found("this simulator has no virtual button"))?;
    button.key(b.pressed);
    Ok(Json(serde_json::json!({"pressed": b.pressed})))
}

/// Answers 408 (as the JSON error) when a request takes longer than `limit`.
async fn deadline(
    limit: std::time::Duration,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    match tokio::time::timeout(limit, next.run(request)).await {
        Ok(response) => response,
        Err(_) => AppError::new(
            StatusCode::REQUEST_TIMEOUT,
            "timeout",
            format!("the request took longer than {} ms: try again ([http] request_timeout_ms)", limit.as_millis()),
        )
        .into_response(),
    }
}
