//! Server-rendered pages (askama templates in `web/templates`). Every page but the sign-in page
//! and the first-run link needs a signed-in caller (else it redirects to the sign-in page); the
//! accounts and audit pages need an admin.

use super::access::{self, Caller};
use super::{AppError, AppState};
use crate::auth::{accounts, audit_chain, digest, Principal, Role};
use crate::perception::detector_set::Status;
use askama::Template;
use askama_web::WebTemplate;
use axum::extract::{Query, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Redirect, Response};
use axum::Extension;
use serde::Deserialize;
use std::sync::Arc;

const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The signed-in caller as the page header shows them.
pub struct Who {
    pub name: String,
    pub role: &'static str,
    pub admin: bool,
    pub has_password: bool,
}

impl From<&Principal> for Who {
    fn from(p: &Principal) -> Who {
        Who { name: p.name.clone(), role: p.role.as_str(), admin: p.role == Role::Admin, has_password: p.has_password }
    }
}

#[derive(Template, WebTemplate)]
#[template(path = "dashboard.html")]
pub struct Dashboard {
    version: &'static str,
    sim: bool,
    who: Option<Who>,
    detectors: Arc<Status>,
}

impl Dashboard {
    /// The model files as `touch.onnx 3f2a9c01b2d4`, for the Grasp card.
    fn model_line(&self) -> String {
        let files = self.detectors.provenance.models.iter().filter(|m| m.file.ends_with(".onnx"));
        files.map(|m| format!("{} {}", m.file, &m.sha256[..12])).collect::<Vec<_>>().join(" · ")
    }

    /// Every file with its whole SHA-256, one a line, for the line's tooltip.
    fn model_hashes(&self) -> String {
        let files = self.detectors.provenance.models.iter();
        files.map(|m| format!("{}  {}", m.sha256, m.file)).collect::<Vec<_>>().join("\n")
    }
}

pub struct StatRow {
    pub name: String,
    pub attempts: i64,
    pub successes: i64,
    pub failures: i64,
    pub rate: String,
    /// The rate's 95 % Wilson interval, "21–94 %".
    pub interval: String,
}

#[derive(Template, WebTemplate)]
#[template(path = "stats.html")]
pub struct StatsPage {
    version: &'static str,
    sim: bool,
    who: Option<Who>,
    rows: Vec<StatRow>,
}

#[derive(Template, WebTemplate)]
#[template(path = "signin.html")]
pub struct SignInPage {
    version: &'static str,
    sim: bool,
    who: Option<Who>,
    next: String,
}

#[derive(Template, WebTemplate)]
#[template(path = "message.html")]
pub struct MessagePage {
    version: &'static str,
    sim: bool,
    who: Option<Who>,
    title: String,
    message: String,
}

#[derive(Template, WebTemplate)]
#[template(path = "admin.html")]
pub struct AdminPage {
    version: &'static str,
    sim: bool,
    who: Option<Who>,
    users: Vec<accounts::User>,
    tokens: Vec<accounts::Token>,
}

#[derive(Template, WebTemplate)]
#[template(path = "audit.html")]
pub struct AuditPage {
    version: &'static str,
    sim: bool,
    who: Option<Who>,
    rows: Vec<AuditRow>,
    older: Option<i64>,
}

pub struct AuditRow {
    pub at: String,
    pub actor: String,
    pub role: String,
    pub address: String,
    pub action: String,
    pub detail: String,
    pub status: String,
}

/// Unix milliseconds as UTC `YYYY-MM-DD HH:MM:SS`.
fn utc(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

fn message(s: &AppState, status: StatusCode, who: Option<Who>, title: &str, text: String) -> Response {
    let page = MessagePage { version: VERSION, sim: s.sim.is_some(), who, title: title.into(), message: text };
    (status, page).into_response()
}

/// The middleware of the pages that need a signed-in caller: without one, the sign-in page.
pub async fn signed_in(State(s): State<AppState>, mut request: Request, next: Next) -> Response {
    match s.access.caller(request.headers()).await {
        Ok(Some(p)) => {
            request.extensions_mut().insert(Caller(p));
            next.run(request).await
        }
        Ok(None) => {
            let path = request.uri().path();
            Redirect::to(&format!("/signin?next={}", if path.starts_with('/') { path } else { "/" })).into_response()
        }
        Err(e) => e.into_response(),
    }
}

pub async fn dashboard(State(s): State<AppState>, Extension(Caller(p)): Extension<Caller>) -> Dashboard {
    Dashboard { version: VERSION, sim: s.sim.is_some(), who: Some(Who::from(&p)), detectors: s.detectors.clone() }
}

pub async fn stats(State(s): State<AppState>, Extension(Caller(p)): Extension<Caller>) -> Result<StatsPage, AppError> {
    let rows = s
        .store
        .object_stats(&Default::default())
        .await?
        .into_iter()
        .map(|o| {
            let percent = |r: f64| format!("{:.0} %", r * 100.0);
            StatRow {
                rate: o.rate.success_rate.map(percent).unwrap_or_else(|| "—".into()),
                interval: match (o.rate.ci_low, o.rate.ci_high) {
                    (Some(l), Some(h)) => format!("{}–{}", percent(l).trim_end_matches(" %"), percent(h)),
                    _ => "—".into(),
                },
                name: o.name,
                attempts: o.rate.attempts,
                successes: o.rate.successes,
                failures: o.rate.failures,
            }
        })
        .collect();
    Ok(StatsPage { version: VERSION, sim: s.sim.is_some(), who: Some(Who::from(&p)), rows })
}

#[derive(Deserialize)]
pub struct NextQuery {
    next: Option<String>,
}

/// Only a path on this site: `/stats`, never `//evil.example`, `https://…` or `/\t/evil.example`
/// (which a browser reads as `//evil.example`): one `/`, then a path character, and no space or
/// control character anywhere.
fn local_path(next: Option<String>) -> String {
    let ok = |n: &str| {
        let second = n.chars().nth(1);
        n.starts_with('/')
            && second.is_none_or(|c| c.is_ascii_alphanumeric() || "-._~%!$&'()*+,;=:@?#".contains(c))
            && n.chars().all(|c| c.is_ascii_graphic() && c != '\\')
    };
    next.filter(|n| ok(n)).unwrap_or_else(|| "/".into())
}

/// Why a first-run request is refused.
#[derive(Debug, PartialEq, Eq)]
enum FirstRunRefusal {
    /// No link is waiting, or this is not it: a wrong secret is answered as a used link, so that
    /// nobody learns whether a link is waiting.
    Used,
    /// Not from this PC.
    NotLoopback,
    Expired,
}

fn first_run_refusal(
    expected: Option<&access::FirstRun>,
    token: Option<&str>,
    address: &str,
    now: std::time::Instant,
) -> Option<FirstRunRefusal> {
    let Some(expected) = expected.filter(|e| token.is_some_and(|got| e.digest == digest(got))) else {
        return Some(FirstRunRefusal::Used);
    };
    if !is_loopback(address) {
        return Some(FirstRunRefusal::NotLoopback);
    }
    (now >= expected.expires).then_some(FirstRunRefusal::Expired)
}

fn is_loopback(address: &str) -> bool {
    address.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// The first-run link is used up or expired: it is forgotten, and its file removed.
fn end_first_run(s: &AppState) {
    let ended = s.access.first_run.lock().unwrap_or_else(|e| e.into_inner()).take();
    if let Some(file) = ended.and_then(|f| f.file) {
        let _ = std::fs::remove_file(file);
    }
}

pub async fn sign_in(State(s): State<AppState>, Query(q): Query<NextQuery>) -> SignInPage {
    SignInPage { version: VERSION, sim: s.sim.is_some(), who: None, next: local_path(q.next) }
}

#[derive(Deserialize)]
pub struct FirstRunQuery {
    token: Option<String>,
}

/// The one-time link the service prints while no account exists: it creates the first admin
/// (`admin`, no password yet) and signs them in.
pub async fn first_run(State(s): State<AppState>, Query(q): Query<FirstRunQuery>, request: Request) -> Response {
    let address = access::address(&request);
    let expected = s.access.first_run.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let refuse = |status: StatusCode, title: &str, text: String| message(&s, status, None, title, text);
    match first_run_refusal(expected.as_ref(), q.token.as_deref(), &address, std::time::Instant::now()) {
        Some(FirstRunRefusal::Used) => {
            return refuse(
                StatusCode::GONE,
                "This link has been used",
                "The first-run link works once, while there is no account. Sign in at /signin, or create an \
                 account on the server with `sixthfinger user add NAME --role admin`."
                    .into(),
            )
        }
        Some(FirstRunRefusal::NotLoopback) => {
            return refuse(
                StatusCode::FORBIDDEN,
                "Open this link on the finger's own PC",
                format!(
                    "The first-run link makes whoever opens it an admin, so it works only in a browser on the PC \
                     that runs sixthfinger (this request came from {address}). Open it there, or create an account \
                     on that PC with `sixthfinger user add NAME --role admin`."
                ),
            )
        }
        Some(FirstRunRefusal::Expired) => {
            end_first_run(&s);
            return refuse(
                StatusCode::GONE,
                "This link has expired",
                "The first-run link works for 30 minutes after start-up. Restart the service for a new one, or \
                 create an account on the server with `sixthfinger user add NAME --role admin`."
                    .into(),
            );
        }
        None => {}
    }
    match s.access.accounts.first_admin("admin", &address).await {
        Ok(Some((secret, p))) => {
            end_first_run(&s);
            let entry = audit_chain::NewAudit {
                actor: p.label(),
                role: Some(p.role),
                address,
                action: "GET /first-run".into(),
                detail: "created the first admin with the one-time link".into(),
                status: Some(303),
            };
            s.access.audit.record(entry);
            let mut r = Redirect::to("/").into_response();
            r.headers_mut()
                .insert(header::SET_COOKIE, s.access.cookie(Some(&secret)).parse().expect("cookie is ASCII"));
            r
        }
        Ok(None) => {
            end_first_run(&s);
            refuse(StatusCode::GONE, "This link has been used", "An account exists already: sign in at /signin.".into())
        }
        Err(e) => AppError::from(e).into_response(),
    }
}

fn admin_only(s: &AppState, p: &Principal) -> Option<Response> {
    (p.role != Role::Admin).then(|| {
        message(
            s,
            StatusCode::FORBIDDEN,
            Some(Who::from(p)),
            "Admins only",
            format!("{} is signed in as {}; this page is for admins.", p.name, p.role),
        )
    })
}

pub async fn admin(State(s): State<AppState>, Extension(Caller(p)): Extension<Caller>) -> Result<Response, AppError> {
    if let Some(refusal) = admin_only(&s, &p) {
        return Ok(refusal);
    }
    let users = s.access.accounts.users().await?;
    let tokens = s.access.accounts.tokens().await?;
    Ok(AdminPage { version: VERSION, sim: s.sim.is_some(), who: Some(Who::from(&p)), users, tokens }.into_response())
}

#[derive(Deserialize)]
pub struct BeforeQuery {
    before: Option<i64>,
}

const AUDIT_PAGE: i64 = 200;

pub async fn audit(
    State(s): State<AppState>,
    Extension(Caller(p)): Extension<Caller>,
    Query(q): Query<BeforeQuery>,
) -> Result<Response, AppError> {
    if let Some(refusal) = admin_only(&s, &p) {
        return Ok(refusal);
    }
    s.access.audit.flush().await;
    let entries = s.access.accounts.audit_log(AUDIT_PAGE, q.before).await?;
    let older = (entries.len() as i64 == AUDIT_PAGE).then(|| entries.last().map(|e| e.id)).flatten();
    let rows = entries
        .into_iter()
        .map(|e| AuditRow {
            at: utc(e.at_ms),
            actor: e.actor,
            role: e.role.unwrap_or_default(),
            address: e.address,
            action: e.action,
            detail: e.detail,
            status: e.status.map(|c| c.to_string()).unwrap_or_else(|| "—".into()),
        })
        .collect();
    Ok(AuditPage { version: VERSION, sim: s.sim.is_some(), who: Some(Who::from(&p)), rows, older }.into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_are_shown_as_utc_dates() {
        assert_eq!(utc(0), "1970-01-01 00:00:00");
        assert_eq!(utc(1_797_379_200_000 + 3_723_000), "2026-12-16 01:02:03");
        assert_eq!(utc(951_782_400_000), "2000-02-29 00:00:00");
    }

    #[test]
    fn the_first_run_link_works_from_this_pc_only_until_it_expires() {
        let now = std::time::Instant::now();
        let link = access::FirstRun { digest: digest("s3cret"), expires: now + access::FirstRun::LIFETIME, file: None };
        let verdict = |token, address, at| first_run_refusal(Some(&link), token, address, at);
        assert_eq!(verdict(Some("s3cret"), "127.0.0.1", now), None);
        assert_eq!(verdict(Some("s3cret"), "::1", now), None);
        assert_eq!(verdict(Some("guess"), "127.0.0.1", now), Some(FirstRunRefusal::Used));
        assert_eq!(verdict(None, "127.0.0.1", now), Some(FirstRunRefusal::Used));
        assert_eq!(verdict(Some("s3cret"), "192.168.1.40", now), Some(FirstRunRefusal::NotLoopback));
        assert_eq!(verdict(Some("s3cret"), "-", now), Some(FirstRunRefusal::NotLoopback));
        let later = now + access::FirstRun::LIFETIME;
        assert_eq!(verdict(Some("s3cret"), "127.0.0.1", later), Some(FirstRunRefusal::Expired));
        assert_eq!(first_run_refusal(None, Some("s3cret"), "127.0.0.1", now), Some(FirstRunRefusal::Used));
    }

    #[test]
    fn after_signing_in_the_page_goes_only_to_a_path_of_this_site() {
        assert_eq!(local_path(Some("/stats".into())), "/stats");
        assert_eq!(local_path(Some("/".into())), "/");
        assert_eq!(local_path(Some("/audit?page=2".into())), "/audit?page=2");
        // A tab, newline or space is dropped by the browser: `/\t/evil.example` is `//evil.example`.
        for evil in [
            "//evil.example/",
            "https://evil.example/",
            "/\\evil.example",
            "stats",
            "/\t/evil.example",
            "/\n/x",
            "/ /x",
        ] {
            assert_eq!(local_path(Some(evil.into())), "/", "{evil}");
        }
        assert_eq!(local_path(None), "/");
    }
}
