//! Who may call which route: every API route has one [`Rule`] in [`rule`], the table the docs
//! repeat (docs/access.md). The middleware finds the caller (a session cookie or a bearer
//! token), refuses with 401 or 403 as the JSON error, takes a free control lease for a
//! therapist's first control action, and writes every change to the audit log.

use super::{AppError, AppState};
use crate::auth::lease::{Holder, Lease, Taken};
use crate::auth::limits::SignInLimits;
use crate::auth::{audit::AuditLog, audit_chain::NewAudit, Accounts, Principal, Role};
use axum::extract::{ConnectInfo, MatchedPath, Request, State};
use axum::http::{header, HeaderMap, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The session cookie's name.
pub const COOKIE: &str = "sixthfinger_session";
/// Its name under TLS: the `__Host-` prefix makes the browser refuse it unless it is `Secure`,
/// for this host alone and for every path, so that no other name on the LAN can set it.
pub const TLS_COOKIE: &str = "__Host-sixthfinger_session";

/// What a route needs of its caller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rule {
    /// Anybody: signing in.
    Open,
    /// Any signed-in caller.
    Read,
    /// Any signed-in caller, always: stopping is always safe.
    Stop,
    /// A therapist: the simulated world (not the finger).
    World,
    /// A therapist: taking or giving back the lease.
    Lease,
    /// The therapist holding the control lease (a free lease is taken).
    Control,
    /// An admin.
    Admin,
}

/// The rule of `method` on `route` (the route as registered under `/api/v1`). A route the
/// table does not name, a read as well as a change, is for admins only, so that a new route is
/// never open by mistake.
pub fn rule(method: &Method, route: &str) -> Rule {
    use Rule::*;
    match (method.as_str(), route) {
        ("POST", "/session") => Open,
        ("POST", "/estop") => Stop,
        ("POST", "/grasp/start" | "/grasp/release" | "/objects" | "/patients" | "/trials")
        | ("POST", "/sessions" | "/sessions/{id}/close" | "/objects/paper-set")
        | ("PUT", "/settings") => Control,
        ("POST", "/sim/pour" | "/sim/button") | ("PUT", "/sim/object" | "/sim/faults") => World,
        ("POST" | "DELETE", "/lease") => Lease,
        // One's own password: any role (the handler allows another's to admins only).
        ("PUT", "/users/{name}/password") => Read,
        (_, r) if r.starts_with("/users") || r.starts_with("/tokens") || r == "/audit" => Admin,
        (
            "GET" | "HEAD",
            "/session"
            | "/lease"
            | "/state"
            | "/settings"
            | "/objects"
            | "/patients"
            | "/trials"
            | "/trials.csv"
            | "/sessions"
            | "/sessions/current"
            | "/sessions/{id}"
            | "/grasps"
            | "/grasps.csv"
            | "/grasps/{id}"
            | "/grasps/{id}/recording"
            | "/stats/objects"
            | "/stats/patients"
            | "/stats/sessions"
            | "/stream"
            | "/sim",
        )
        | ("DELETE", "/session") => Read,
        _ => Admin,
    }
}

/// Sign-in and lease state shared by the handlers.
#[derive(Clone)]
pub struct Access {
    pub accounts: Accounts,
    pub lease: Lease,
    pub limits: SignInLimits,
    pub idle: Duration,
    /// Cookies carry `Secure` (the service runs on TLS).
    pub secure_cookies: bool,
    /// The one-time first-run link, while no account exists and it has not expired.
    pub first_run: Arc<Mutex<Option<FirstRun>>>,
    pub audit: AuditLog,
}

/// The one-time link that creates the first admin: accepted from this machine only, once,
/// within [`FirstRun::LIFETIME`] of start-up.
#[derive(Clone, Debug)]
pub struct FirstRun {
    /// The digest of the link's secret.
    pub digest: String,
    pub expires: std::time::Instant,
    /// The file the link was written to (under systemd, instead of the journal); removed once
    /// the link is used or expires.
    pub file: Option<std::path::PathBuf>,
}

impl FirstRun {
    pub const LIFETIME: Duration = Duration::from_secs(30 * 60);
}

/// The signed-in caller, as handlers find it in the request's extensions.
#[derive(Clone, Debug)]
pub struct Caller(pub Principal);

/// What a handler adds to its audit line: the detail, and the actor where the caller is not yet
/// known (signing in).
#[derive(Clone, Debug, Default)]
pub struct AuditNote {
    pub actor: Option<(String, Role)>,
    pub detail: String,
    /// A read that is audited as a change is (patient records, exports).
    pub audited_read: bool,
}

impl AuditNote {
    pub fn detail(detail: impl Into<String>) -> AuditNote {
        AuditNote { actor: None, detail: detail.into(), audited_read: false }
    }

    /// The audit line of a read of records: what was read.
    pub fn read(detail: impl Into<String>) -> AuditNote {
        AuditNote { actor: None, detail: detail.into(), audited_read: true }
    }
}

fn cookie_value<'a>(headers: &'a HeaderMap, name: &str) -> Option<&'a str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(k, _)| *k == name)
        .map(|(_, v)| v)
}

impl Access {
    /// Who sent `headers`: a bearer token, else a session cookie; `None` for nobody (or a
    /// credential that no longer stands).
    pub async fn caller(&self, headers: &HeaderMap) -> Result<Option<Principal>, AppError> {
        let bearer = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")));
        if let Some(token) = bearer {
            return Ok(self.accounts.token(token.trim()).await?);
        }
        match self.session_secret(headers) {
            Some(secret) => Ok(self.accounts.session(secret, self.idle).await?),
            None => Ok(None),
        }
    }

    /// The lease's holder, freed first if their session ended or their token was revoked.
    pub async fn holder(&self) -> Result<Option<Holder>, AppError> {
        let Some(h) = self.lease.holder() else { return Ok(None) };
        if self.accounts.still_valid(h.credential, self.idle).await? {
            return Ok(Some(h));
        }
        if self.lease.give_back(h.credential) {
            self.audit.record(NewAudit {
                actor: h.name.clone(),
                role: Some(h.role),
                address: "-".into(),
                action: "lease ended".into(),
                detail: format!("{}'s control lease ended with their session or token", h.name),
                status: None,
            });
        }
        Ok(None)
    }

    /// Gives `p` the lease (see [`Lease::take`]), or the 403 that names its holder.
    pub async fn take_lease(&self, p: &Principal, take_over: bool) -> Result<Taken, AppError> {
        self.holder().await?;
        self.lease.take(p, take_over).map_err(|h| {
            AppError::new(
                StatusCode::FORBIDDEN,
                "lease_held",
                format!(
                    "the finger is controlled by {} ({}): take over with POST /api/v1/lease {{\"take_over\": true}}, \
                     or ask them to give it back",
                    h.name, h.role
                ),
            )
        })
    }

    /// The secret of the session cookie `headers` carry, if any.
    pub fn session_secret<'h>(&self, headers: &'h HeaderMap) -> Option<&'h str> {
        cookie_value(headers, self.cookie_name())
    }

    /// The session cookie's name: [`TLS_COOKIE`] under TLS, else [`COOKIE`].
    pub fn cookie_name(&self) -> &'static str {
        if self.secure_cookies {
            TLS_COOKIE
        } else {
            COOKIE
        }
    }

    /// A `Set-Cookie` value for `secret`; `None` clears the cookie.
    pub fn cookie(&self, secret: Option<&str>) -> String {
        let (name, secure) = (self.cookie_name(), if self.secure_cookies { "; Secure" } else { "" });
        match secret {
            Some(s) => format!("{name}={s}; Path=/; HttpOnly; SameSite=Strict{secure}"),
            None => format!("{name}=; Path=/; HttpOnly; SameSite=Strict; Max-Age=0{secure}"),
        }
    }
}

/// The caller's address, where the server knows it.
pub fn address(request: &Request) -> String {
    request.extensions().get::<ConnectInfo<SocketAddr>>().map(|c| c.0.ip().to_string()).unwrap_or_else(|| "-".into())
}

fn unauthorized() -> AppError {
    AppError::new(
        StatusCode::UNAUTHORIZED,
        "unauthenticated",
        "sign in first (POST /api/v1/session, or the dashboard's sign-in page), or send an API token as \
         `Authorization: Bearer …` (`sixthfinger token add`); a session ends after its idle time or at sign-out",
    )
}

fn forbidden(p: &Principal, needs: &str) -> AppError {
    AppError::new(
        StatusCode::FORBIDDEN,
        "forbidden",
        format!("{} is signed in as {}; this needs {needs} (an admin can change roles)", p.label(), p.role),
    )
}

/// Whether `caller` may follow `rule`; for a control action, the lease it took on the way.
async fn permit(access: &Access, rule: Rule, caller: Option<&Principal>) -> Result<Option<Taken>, AppError> {
    if rule == Rule::Open {
        return Ok(None);
    }
    let p = caller.ok_or_else(unauthorized)?;
    match rule {
        Rule::Open | Rule::Read | Rule::Stop => Ok(None),
        Rule::World | Rule::Lease if p.role >= Role::Therapist => Ok(None),
        Rule::World | Rule::Lease => Err(forbidden(p, "a therapist")),
        Rule::Admin if p.role == Role::Admin => Ok(None),
        Rule::Admin => Err(forbidden(p, "an admin")),
        Rule::Control if p.role >= Role::Therapist => access.take_lease(p, false).await.map(Some),
        Rule::Control => Err(forbidden(p, "a therapist holding the control lease")),
    }
}

/// How long the e-stop's audit line waits to learn who pressed it, after the stop is done.
const ESTOP_WHO_WAIT: Duration = Duration::from_secs(2);

/// The middleware of the API's routes. What it lets through runs to its end, its audit line
/// included, on a task of its own: a request cut by the deadline (or a client that hangs up)
/// still has its effect audited.
pub async fn enforce(State(s): State<AppState>, matched: MatchedPath, request: Request, next: Next) -> Response {
    let route = matched.as_str().trim_start_matches("/api/v1").to_string();
    let rule = rule(request.method(), &route);
    let work = async move {
        if rule == Rule::Stop {
            stop_first(s, request, next).await
        } else {
            checked(s, rule, request, next).await
        }
    };
    match tokio::spawn(work).await {
        Ok(response) => response,
        Err(e) => {
            tracing::error!("a request's handler failed: {e}");
            AppError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", "the request failed; see the service log")
                .into_response()
        }
    }
}

/// The e-stop reaches the control thread before anything waits on the database: stopping is
/// always safe, so it needs no caller (the same-origin checks, which need no database, have
/// passed). Who pressed it is looked up afterwards for the audit line: `unknown` where the
/// session had ended or the database did not answer in time.
async fn stop_first(s: AppState, request: Request, next: Next) -> Response {
    let (headers, address, action) = (request.headers().clone(), address(&request), action(&request));
    let response = next.run(request).await;
    let (actor, role) = match tokio::time::timeout(ESTOP_WHO_WAIT, s.access.caller(&headers)).await {
        Ok(Ok(Some(p))) => (p.label(), Some(p.role)),
        Ok(Ok(None)) => ("unknown (not signed in)".to_string(), None),
        Ok(Err(e)) => {
            tracing::error!("e-stop from an unverified caller at {address}: {}", e.message);
            ("unknown (the database did not say)".to_string(), None)
        }
        Err(_) => ("unknown (the database did not answer in time)".to_string(), None),
    };
    let note = response.extensions().get::<AuditNote>().cloned().unwrap_or_default();
    let status = Some(response.status().as_u16());
    s.access.audit.record(NewAudit { actor, role, address, action, detail: note.detail, status });
    response
}

fn action(request: &Request) -> String {
    format!("{} {}", request.method(), request.uri().path().trim_start_matches("/api/v1"))
}

/// Every route but the e-stop: the caller is found and the rule applied, then the handler runs.
async fn checked(s: AppState, rule: Rule, mut request: Request, next: Next) -> Response {
    let changes = !matches!(*request.method(), Method::GET | Method::HEAD);
    let (address, action) = (address(&request), action(&request));
    let caller = match s.access.caller(request.headers()).await {
        Ok(c) => c,
        Err(e) => return e.into_response(),
    };
    let (response, mut note) = match permit(&s.access, rule, caller.as_ref()).await {
        Err(e) => (e.into_response(), AuditNote::default()),
        Ok(taken) => {
            if let Some(p) = &caller {
                request.extensions_mut().insert(Caller(p.clone()));
            }
            let response = next.run(request).await;
            let mut note = response.extensions().get::<AuditNote>().cloned().unwrap_or_default();
            let lease = match taken {
                Some(Taken::Free) => "took the free control lease".to_string(),
                _ => String::new(),
            };
            note.detail = [lease, note.detail].into_iter().filter(|d| !d.is_empty()).collect::<Vec<_>>().join("; ");
            (response, note)
        }
    };
    if changes || note.audited_read {
        let (actor, role) = match (note.actor.take(), &caller) {
            (Some((name, role)), _) => (name, Some(role)),
            (None, Some(p)) => (p.label(), Some(p.role)),
            (None, None) => ("-".to_string(), None),
        };
        let entry =
            NewAudit { actor, role, address, action, detail: note.detail, status: Some(response.status().as_u16()) };
        s.access.audit.record(entry);
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_names_every_kind_of_route() {
        let r = |m: Method, p: &str| rule(&m, p);
        assert_eq!(r(Method::POST, "/session"), Rule::Open);
        assert_eq!(r(Method::GET, "/session"), Rule::Read);
        assert_eq!(r(Method::GET, "/stream"), Rule::Read);
        assert_eq!(r(Method::POST, "/estop"), Rule::Stop);
        assert_eq!(r(Method::POST, "/grasp/start"), Rule::Control);
        assert_eq!(r(Method::PUT, "/settings"), Rule::Control);
        assert_eq!(r(Method::PUT, "/sim/faults"), Rule::World);
        assert_eq!(r(Method::POST, "/lease"), Rule::Lease);
        assert_eq!(r(Method::GET, "/audit"), Rule::Admin);
        assert_eq!(r(Method::GET, "/users"), Rule::Admin);
        assert_eq!(r(Method::GET, "/a-route-added-later"), Rule::Admin, "a read the table does not name");
        assert_eq!(r(Method::GET, "/grasps/{id}/recording"), Rule::Read);
        assert_eq!(r(Method::PUT, "/users/{name}/password"), Rule::Read);
        assert_eq!(r(Method::POST, "/something/new"), Rule::Admin, "an unlisted change is closed");
    }

    #[test]
    fn the_session_cookie_is_found_among_others() {
        let mut h = HeaderMap::new();
        h.insert(header::COOKIE, "theme=dark; sixthfinger_session=abc123; x=y".parse().unwrap());
        assert_eq!(cookie_value(&h, COOKIE), Some("abc123"));
        h.insert(header::COOKIE, "sixthfinger_session_old=zzz".parse().unwrap());
        assert_eq!(cookie_value(&h, COOKIE), None);
    }
}
