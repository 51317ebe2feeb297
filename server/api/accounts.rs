//! Signing in and out, the control lease, accounts, tokens and the audit log.

use super::access::{address, AuditNote, Caller};
use super::{ApiJson, ApiPath, ApiQuery, ApiResult, AppError, AppState};
use crate::auth::lease::{Holder, Taken};
use crate::auth::{accounts, audit_chain, Credential, Principal, Role};
use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::time::Instant;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignIn {
    username: String,
    password: String,
}

#[derive(Serialize)]
struct LeaseView {
    holder: Option<Holder>,
    /// Whether the caller holds it.
    mine: bool,
}

async fn lease_view(s: &AppState, p: &Principal) -> ApiResult<LeaseView> {
    let holder = s.access.holder().await?;
    let mine = holder.as_ref().is_some_and(|h| h.credential == p.credential);
    Ok(LeaseView { holder, mine })
}

fn who(p: &Principal) -> serde_json::Value {
    let via = match p.credential {
        Credential::Session(_) => "session",
        Credential::Token(_) => "token",
    };
    json!({"username": p.name, "role": p.role, "via": via, "has_password": p.has_password})
}

/// `POST /session`: checks the password (within the sign-in limits) and sets the cookie.
pub async fn sign_in(State(s): State<AppState>, request: Request) -> Response {
    let address = address(&request);
    // The session this browser had, if any: a new sign-in replaces it.
    let previous = s.access.session_secret(request.headers()).map(str::to_string);
    let max = s.limits.max_body_bytes as usize;
    let body = match axum::body::to_bytes(request.into_body(), max).await {
        Ok(b) => b,
        Err(_) => {
            let message = format!("A sign-in is a small JSON body; this one is over {max} bytes.");
            return AppError::new(StatusCode::PAYLOAD_TOO_LARGE, "too_large", message).into_response();
        }
    };
    let b: SignIn = match super::json_body(&body) {
        Ok(b) => b,
        Err(e) => return e.into_response(),
    };
    let username = b.username.trim().to_string();
    // The audit line of a refused or failed attempt is nobody's (`-`): what was typed as the name
    // goes into its detail only where it is an account's name, never as an actor that anybody
    // could forge, nor a password typed into the wrong box.
    let attempted = |s: &AppState| {
        let (accounts, name) = (s.access.accounts.clone(), username.clone());
        async move {
            match accounts::check_name("username", &name) {
                Ok(name) if accounts.user_exists(&name).await.unwrap_or(false) => format!("`{name}`"),
                _ => "a name that is no account's".to_string(),
            }
        }
    };
    let refused = |e: AppError, retry: u64, detail: String| {
        let mut r = e.into_response();
        r.headers_mut().insert(header::RETRY_AFTER, retry.into());
        r.extensions_mut().insert(AuditNote::detail(detail));
        r
    };
    let attempt = match s.access.limits.begin(&username, &address, Instant::now()) {
        Ok(attempt) => attempt,
        Err(wait) => {
            let secs = wait.as_secs().max(1);
            let e = AppError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "too_many_sign_ins",
                format!(
                    "Too many failed sign-ins for this name from this computer ({address}), or for this name from \
                     elsewhere. Try again in {secs} s, or ask an admin to set a new password."
                ),
            );
            return refused(e, secs, format!("sign-in refused for {}: too many failures", attempted(&s).await));
        }
    };
    let verified = match s.access.limits.check_permit().await {
        Ok(permit) => {
            let result = s.access.accounts.sign_in(&username, &b.password, &address).await;
            drop(permit);
            result
        }
        Err(crate::auth::limits::Busy) => {
            s.access.limits.unchecked(attempt);
            let e = AppError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "busy",
                "Too many sign-ins are being checked at once. Try again in a moment.",
            );
            return refused(e, 1, "sign-in refused: too many at once".into());
        }
    };
    match verified {
        Ok(Some((secret, p))) => {
            s.access.limits.succeeded(attempt);
            if let Some(old) = previous {
                if let Err(e) = s.access.accounts.end_session_of(&old).await {
                    tracing::warn!("cannot end the session this browser had before signing in again: {e}");
                }
            }
            let mut r = (StatusCode::OK, Json(who(&p))).into_response();
            r.headers_mut()
                .insert(header::SET_COOKIE, s.access.cookie(Some(&secret)).parse().expect("cookie is ASCII"));
            r.extensions_mut().insert(AuditNote {
                actor: Some((p.label(), p.role)),
                detail: "signed in".into(),
                audited_read: false,
            });
            r
        }
        Ok(None) => {
            let mut r = AppError::new(
                StatusCode::UNAUTHORIZED,
                "bad_credentials",
                "Wrong user name or password. An admin can set a new password on the Accounts page.",
            )
            .into_response();
            r.extensions_mut().insert(AuditNote::detail(format!("sign-in failed for {}", attempted(&s).await)));
            r
        }
        Err(e) => AppError::from(e).into_response(),
    }
}

/// `GET /session`: who is signed in, and the lease.
pub async fn session(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
) -> ApiResult<Json<serde_json::Value>> {
    let mut v = who(&p);
    v["lease"] = serde_json::to_value(lease_view(&s, &p).await?).expect("lease serialises");
    Ok(Json(v))
}

/// `DELETE /session`: signs out; the lease, if held, is given back.
pub async fn sign_out(State(s): State<AppState>, Extension(Caller(p)): Extension<Caller>) -> ApiResult<Response> {
    let Credential::Session(id) = p.credential else {
        return Err(AppError::new(
            StatusCode::BAD_REQUEST,
            "not_a_session",
            "an API token does not sign out: revoke it with `sixthfinger token revoke NAME`",
        ));
    };
    s.access.accounts.end_session(id).await?;
    s.access.lease.give_back(p.credential);
    let mut r = Json(json!({"ok": true})).into_response();
    r.headers_mut().insert(header::SET_COOKIE, s.access.cookie(None).parse().expect("cookie is ASCII"));
    r.extensions_mut().insert(AuditNote::detail("signed out"));
    Ok(r)
}

pub async fn get_lease(State(s): State<AppState>, Extension(Caller(p)): Extension<Caller>) -> ApiResult<Response> {
    Ok(Json(lease_view(&s, &p).await?).into_response())
}

#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct TakeBody {
    #[serde(default)]
    take_over: bool,
}

/// `POST /lease`: takes a free lease, or another therapist's with `{"take_over": true}`.
pub async fn take_lease(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
    super::ApiBody(body): super::ApiBody,
) -> ApiResult<Response> {
    let b: TakeBody = super::optional_body(&body)?;
    let detail = match s.access.take_lease(&p, b.take_over).await? {
        Taken::TookOver(from) => format!("took the control lease over from {}", from.name),
        Taken::Free => "took the free control lease".into(),
        Taken::AlreadyTheirs => String::new(),
    };
    let mut r = Json(lease_view(&s, &p).await?).into_response();
    r.extensions_mut().insert(AuditNote::detail(detail));
    Ok(r)
}

/// `DELETE /lease`: gives the lease back.
pub async fn give_back_lease(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
) -> ApiResult<Response> {
    if !s.access.lease.give_back(p.credential) {
        return Err(AppError::new(
            StatusCode::FORBIDDEN,
            "no_lease",
            "you do not hold the control lease, so there is nothing to give back (GET /api/v1/lease says who does)",
        ));
    }
    let mut r = Json(lease_view(&s, &p).await?).into_response();
    r.extensions_mut().insert(AuditNote::detail("gave the control lease back"));
    Ok(r)
}

pub async fn users(State(s): State<AppState>) -> ApiResult<Json<Vec<accounts::User>>> {
    Ok(Json(s.access.accounts.users().await?))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewUser {
    username: String,
    role: Role,
    password: String,
}

fn noted(status: StatusCode, body: serde_json::Value, detail: String) -> Response {
    let mut r = (status, Json(body)).into_response();
    r.extensions_mut().insert(AuditNote::detail(detail));
    r
}

pub async fn add_user(State(s): State<AppState>, ApiJson(u): ApiJson<NewUser>) -> ApiResult<Response> {
    s.access.accounts.add_user(&u.username, u.role, Some(&u.password)).await?;
    Ok(noted(
        StatusCode::CREATED,
        json!({"username": u.username, "role": u.role}),
        format!("added account {} ({})", u.username, u.role),
    ))
}

pub async fn remove_user(State(s): State<AppState>, ApiPath(name): ApiPath<String>) -> ApiResult<Response> {
    s.access.accounts.remove_user(&name).await?;
    Ok(noted(StatusCode::OK, json!({"ok": true}), format!("removed account {name}")))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewPassword {
    password: String,
    /// One's own password, where the account has one: a session left open on another's PC must
    /// not be enough to take the account over.
    #[serde(default)]
    current_password: Option<String>,
}

/// `PUT /users/{name}/password`: one's own, or (an admin) anybody's. The account's other
/// sessions end.
pub async fn set_password(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
    ApiPath(name): ApiPath<String>,
    ApiJson(b): ApiJson<NewPassword>,
) -> ApiResult<Response> {
    let own = matches!(p.credential, Credential::Session(_)) && p.name == name;
    if !own && p.role != Role::Admin {
        return Err(AppError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            format!("{} may set only their own password; an admin sets another's", p.label()),
        ));
    }
    if own && p.has_password {
        let wrong = || AppError::invalid("current_password", "is not this account's password: type the current one");
        let current = b.current_password.as_deref().ok_or_else(wrong)?;
        // Checked as a sign-in is: counted first, and in turn with the other password checks.
        let address = "password change".to_string();
        let attempt = s.access.limits.begin(&p.name, &address, Instant::now()).map_err(|wait| {
            AppError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "too_many_sign_ins",
                format!("Too many wrong current passwords. Try again in {} s.", wait.as_secs().max(1)),
            )
        })?;
        let Ok(permit) = s.access.limits.check_permit().await else {
            s.access.limits.unchecked(attempt);
            return Err(AppError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "busy",
                "Too many passwords are being checked. Try again.",
            ));
        };
        let right = s.access.accounts.password_matches(&p.name, current).await?;
        drop(permit);
        if !right {
            return Err(wrong());
        }
        s.access.limits.succeeded(attempt);
    }
    let keep = match p.credential {
        Credential::Session(id) if own => Some(id),
        _ => None,
    };
    s.access.accounts.set_password(&name, &b.password, keep).await?;
    Ok(noted(StatusCode::OK, json!({"ok": true}), format!("set the password of {name}")))
}

pub async fn tokens(State(s): State<AppState>) -> ApiResult<Json<Vec<accounts::Token>>> {
    Ok(Json(s.access.accounts.tokens().await?))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewToken {
    name: String,
    role: Role,
    /// Days it works; absent: until it is revoked.
    #[serde(default)]
    expires_days: Option<u32>,
}

/// `POST /tokens`: the token is in the answer, once. The admin who adds it owns it.
pub async fn add_token(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
    ApiJson(t): ApiJson<NewToken>,
) -> ApiResult<Response> {
    let secret = s.access.accounts.add_token(&t.name, t.role, &p.name, t.expires_days).await?;
    let expires = t.expires_days.map(|d| format!(", for {d} days")).unwrap_or_default();
    Ok(noted(
        StatusCode::CREATED,
        json!({"name": t.name, "role": t.role, "owner": p.name, "expires_days": t.expires_days, "token": secret}),
        format!("added token {} ({}{expires})", t.name, t.role),
    ))
}

pub async fn revoke_token(State(s): State<AppState>, ApiPath(name): ApiPath<String>) -> ApiResult<Response> {
    s.access.accounts.revoke_token(&name).await?;
    Ok(noted(StatusCode::OK, json!({"ok": true}), format!("revoked token {name}")))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuditQuery {
    limit: Option<i64>,
    before: Option<i64>,
}

pub async fn audit(
    State(s): State<AppState>,
    ApiQuery(q): ApiQuery<AuditQuery>,
) -> ApiResult<Json<Vec<audit_chain::AuditEntry>>> {
    let limit = q.limit.unwrap_or(100);
    if !(1..=1000).contains(&limit) {
        return Err(AppError::invalid("limit", format!("limit must be between 1 and 1000, got {limit}")));
    }
    s.access.audit.flush().await;
    Ok(Json(s.access.accounts.audit_log(limit, q.before).await?))
}
