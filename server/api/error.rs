//! One error type for every handler: it logs the cause and answers with a stable JSON shape,
//! `{"error": {"code", "message", "field"}}`, whose message tells the user what to do.

use crate::control::ControlError;
use crate::domain::settings::SettingsError;
use crate::store::StoreError;
use axum::extract::path::ErrorKind;
use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;

#[derive(Debug)]
pub struct AppError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    pub field: Option<String>,
}

impl AppError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> AppError {
        AppError { status, code, message: message.into(), field: None }
    }

    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> AppError {
        AppError {
            status: StatusCode::UNPROCESSABLE_ENTITY,
            code: "invalid",
            message: message.into(),
            field: Some(field.into()),
        }
    }

    /// A body or query that could not be parsed, with the field it names (see [`field_of`]).
    pub fn bad_body(status: StatusCode, message: String) -> AppError {
        let field = field_of(&message);
        AppError { status, code: "bad_request", message, field }
    }

    pub fn not_found(message: impl Into<String>) -> AppError {
        AppError::new(StatusCode::NOT_FOUND, "not_found", message)
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::error!(code = self.code, "{}", self.message);
        } else {
            tracing::debug!(code = self.code, "{}", self.message);
        }
        let body = serde_json::json!({"error": {"code": self.code, "message": self.message, "field": self.field}});
        (self.status, Json(body)).into_response()
    }
}

impl From<ControlError> for AppError {
    fn from(e: ControlError) -> AppError {
        let (status, code) = match &e {
            ControlError::Refused(_) | ControlError::NoFrame | ControlError::SensorLost(_) => {
                (StatusCode::CONFLICT, "refused")
            }
            ControlError::Actuator(_) => (StatusCode::BAD_GATEWAY, "servo"),
            ControlError::TorqueOffFailed(_) => (StatusCode::BAD_GATEWAY, "torque_off_failed"),
            ControlError::Busy => (StatusCode::SERVICE_UNAVAILABLE, "busy"),
            ControlError::Stopped => (StatusCode::SERVICE_UNAVAILABLE, "control_stopped"),
        };
        AppError::new(status, code, e.to_string())
    }
}

impl From<StoreError> for AppError {
    fn from(e: StoreError) -> AppError {
        match e {
            StoreError::NotFound(m) => AppError::not_found(m),
            StoreError::Conflict { field, message } => {
                AppError { status: StatusCode::CONFLICT, code: "conflict", message, field: Some(field.into()) }
            }
            StoreError::Invalid { field, message } => AppError::invalid(field, format!("{field}: {message}")),
            other => AppError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "database",
                format!("the database failed ({other}); nothing was saved: check the disk and the service log"),
            ),
        }
    }
}

impl From<crate::validate::Invalid> for AppError {
    fn from(e: crate::validate::Invalid) -> AppError {
        let message = format!("{} {}, got {}", e.key, e.reason, e.value);
        AppError::invalid(e.key, message)
    }
}

impl From<SettingsError> for AppError {
    fn from(e: SettingsError) -> AppError {
        AppError::invalid(e.field.clone(), e.to_string())
    }
}

impl From<JsonRejection> for AppError {
    fn from(r: JsonRejection) -> AppError {
        let status = match r {
            JsonRejection::MissingJsonContentType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            JsonRejection::JsonSyntaxError(_) => StatusCode::BAD_REQUEST,
            _ if r.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                return AppError::new(
                    StatusCode::PAYLOAD_TOO_LARGE,
                    "too_large",
                    "the body is larger than this service takes ([http] max_body_bytes): send less",
                )
            }
            _ => StatusCode::UNPROCESSABLE_ENTITY,
        };
        AppError::bad_body(status, r.body_text())
    }
}

impl From<QueryRejection> for AppError {
    fn from(r: QueryRejection) -> AppError {
        AppError::bad_body(StatusCode::BAD_REQUEST, r.body_text())
    }
}

impl From<PathRejection> for AppError {
    fn from(r: PathRejection) -> AppError {
        let field = match &r {
            PathRejection::FailedToDeserializePathParams(e) => match e.kind() {
                ErrorKind::ParseErrorAtKey { key, .. }
                | ErrorKind::InvalidUtf8InPathParam { key }
                | ErrorKind::DeserializeError { key, .. } => Some(key.clone()),
                _ => None,
            },
            _ => None,
        };
        AppError { status: StatusCode::BAD_REQUEST, code: "bad_request", message: r.body_text(), field }
    }
}

impl From<WebSocketUpgradeRejection> for AppError {
    fn from(r: WebSocketUpgradeRejection) -> AppError {
        AppError::new(r.status(), "bad_request", format!("{}: open it as a WebSocket (ws://…)", r.body_text()))
    }
}

/// The field a parse error is about. serde (through `serde_path_to_error`, as axum's extractors
/// use it) puts the path of the value first (`outcome: unknown variant `maybe`…`); a field that
/// is unknown or missing is named in backquotes after the fact (`unknown field `x``).
pub fn field_of(message: &str) -> Option<String> {
    let detail = message.rsplit_once("target type: ").or_else(|| message.rsplit_once("query string: "));
    let detail = detail.map_or(message, |(_, d)| d);
    if let Some((path, _)) = detail.split_once(": ") {
        let is_path = |c: char| c.is_ascii_alphanumeric() || "_.[]".contains(c);
        if !path.is_empty() && path != "." && path.chars().all(is_path) {
            return Some(path.to_string());
        }
    }
    ["unknown field `", "missing field `", "duplicate field `"]
        .iter()
        .find_map(|marker| detail.split_once(marker))
        .and_then(|(_, rest)| rest.split('`').next())
        .map(str::to_string)
}

/// A JSON body whose rejections are [`AppError`]s.
#[derive(axum::extract::FromRequest)]
#[from_request(via(axum::Json), rejection(AppError))]
pub struct ApiJson<T>(pub T);

/// A raw body (an optional JSON body, parsed by the handler) whose rejections are [`AppError`]s.
pub struct ApiBody(pub axum::body::Bytes);

impl<S: Send + Sync> axum::extract::FromRequest<S> for ApiBody {
    type Rejection = AppError;

    async fn from_request(request: axum::extract::Request, state: &S) -> Result<ApiBody, AppError> {
        Ok(ApiBody(axum::body::Bytes::from_request(request, state).await?))
    }
}

impl From<axum::extract::rejection::BytesRejection> for AppError {
    fn from(r: axum::extract::rejection::BytesRejection) -> AppError {
        if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            return AppError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "too_large",
                "the body is larger than this service takes ([http] max_body_bytes): send less",
            );
        }
        AppError::bad_body(StatusCode::BAD_REQUEST, r.body_text())
    }
}

/// Path parameters whose rejections are [`AppError`]s.
#[derive(axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(AppError))]
pub struct ApiPath<T>(pub T);

/// A query string whose rejections are [`AppError`]s.
#[derive(axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(AppError))]
pub struct ApiQuery<T>(pub T);

pub type ApiResult<T> = Result<T, AppError>;

#[cfg(test)]
mod tests {
    use super::field_of;

    #[test]
    fn the_field_named_is_the_field_not_the_value() {
        let cases = [
            (
                "Failed to deserialize the JSON body into the target type: outcome: unknown variant `maybe`, \
                 expected one of `success`, `failure` at line 1 column 18",
                Some("outcome"),
            ),
            ("Failed to deserialize the JSON body into the target type: unknown field `objectid`, expected `object_id`", Some("objectid")),
            ("Failed to deserialize query string: limit: invalid digit found in string", Some("limit")),
            ("object_id: invalid type: string \"abc\", expected i64 at line 1 column 17", Some("object_id")),
            ("missing field `name` at line 1 column 2", Some("name")),
            ("Failed to parse the request body as JSON: key must be a string at line 1 column 2", None),
        ];
        for (message, field) in cases {
            assert_eq!(field_of(message).as_deref(), field, "{message}");
        }
    }
}
