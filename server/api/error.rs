//! One error type for every handler: it logs the cause and answers with a stable JSON shape,
//! `{"error": {"code", "message", "field"}}`, whose message tells the user what to do.

use crate::control::settings::SettingsError;
use crate::control::ControlError;
use crate::store::StoreError;
use axum::extract::rejection::JsonRejection;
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

    /// A body that could not be parsed. serde names the offending field in backquotes
    /// (`` unknown field `x` ``): pass it on as `field`.
    pub fn bad_body(status: StatusCode, message: String) -> AppError {
        let field = message.split('`').nth(1).map(str::to_string);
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
            ControlError::NotSimulated => (StatusCode::NOT_FOUND, "not_simulated"),
            ControlError::Actuator(_) => (StatusCode::BAD_GATEWAY, "servo"),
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
            StoreError::Conflict(m) => AppError::new(StatusCode::CONFLICT, "conflict", m),
            StoreError::Invalid { field, message } => AppError::invalid(field, format!("{field}: {message}")),
            other => AppError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "database",
                format!("the database failed ({other}); nothing was saved: check the disk and the service log"),
            ),
        }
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
            _ => StatusCode::UNPROCESSABLE_ENTITY,
        };
        AppError::bad_body(status, r.body_text())
    }
}

/// A JSON body whose rejections are [`AppError`]s.
#[derive(axum::extract::FromRequest)]
#[from_request(via(axum::Json), rejection(AppError))]
pub struct ApiJson<T>(pub T);

pub type ApiResult<T> = Result<T, AppError>;
