//! What keeps other web sites out: every request must name this service in its `Host` (a page
//! that rebinds its own domain to this address cannot reach it); a request that changes
//! anything must say `Content-Type: application/json` (which a cross-site form or `no-cors`
//! fetch cannot send, and this service answers no CORS preflight) and, where the browser says
//! where it comes from (`Origin`, `Sec-Fetch-Site`), come from the dashboard's own origin; a
//! WebSocket from another origin is refused. Every answer carries the headers that keep the
//! pages from being framed, sniffed or fed another site's scripts.

use super::AppError;
use axum::extract::{Request, State};
use axum::http::header::{self, HeaderMap, HeaderValue};
use axum::http::{Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::IpAddr;
use std::sync::Arc;

/// The names and addresses this service answers to (host only, no port, lower case).
#[derive(Clone, Debug)]
pub struct Hosts(Arc<[String]>);

impl Hosts {
    /// `localhost`, the loopback addresses, the address the server is bound to (unless it is
    /// the unspecified one) and the configured `names`.
    pub fn new(bind: IpAddr, names: &[String]) -> Hosts {
        let mut all: Vec<String> = ["localhost", "127.0.0.1", "::1"].map(String::from).into();
        if !bind.is_unspecified() {
            all.push(bind.to_string());
        }
        all.extend(names.iter().map(|n| n.trim().trim_start_matches('[').trim_end_matches(']').to_ascii_lowercase()));
        Hosts(all.into())
    }

    /// Whether `host` (a `Host` header: name or address, with or without a port) is one of ours.
    pub fn allows(&self, host: &str) -> bool {
        let name = host_name(host).to_ascii_lowercase();
        self.0.contains(&name)
    }

    pub fn names(&self) -> String {
        self.0.join(", ")
    }
}

/// The host part of a `Host` header: `[::1]:8080` → `::1`, `name:8080` → `name`.
fn host_name(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or(rest);
    }
    match host.rsplit_once(':') {
        Some((name, port)) if port.chars().all(|c| c.is_ascii_digit()) => name,
        _ => host,
    }
}

fn refused(status: StatusCode, code: &'static str, message: String) -> Response {
    let mut r = AppError::new(status, code, message).into_response();
    r.extensions_mut().insert(RefusalCode(code));
    r
}

/// Why a request is refused, if it is: `None` lets it through.
fn check(hosts: &Hosts, method: &Method, path: &str, headers: &HeaderMap) -> Option<Response> {
    let text = |name: header::HeaderName| headers.get(name).and_then(|v| v.to_str().ok());
    let Some(host) = text(header::HOST).filter(|h| hosts.allows(h)) else {
        return Some(refused(
            StatusCode::MISDIRECTED_REQUEST,
            "unknown_host",
            format!(
                "this service answers to {}, not to the name in this request ({}): open it by one of those, or \
                 add the name to [server] hosts",
                hosts.names(),
                text(header::HOST).unwrap_or("none")
            ),
        ));
    };
    let changes = !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS);
    let websocket = text(header::UPGRADE).is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
    if changes || websocket {
        if let Some(origin) = text(header::ORIGIN) {
            let ours = [format!("http://{host}"), format!("https://{host}")];
            if !ours.iter().any(|o| o.eq_ignore_ascii_case(origin)) {
                return Some(refused(
                    StatusCode::FORBIDDEN,
                    "cross_origin",
                    format!("requests from {origin} may not control or watch the finger: use the dashboard at http://{host}/"),
                ));
            }
        }
        if let Some(site) = text(header::HeaderName::from_static("sec-fetch-site")) {
            if site != "same-origin" && site != "none" {
                return Some(refused(
                    StatusCode::FORBIDDEN,
                    "cross_origin",
                    format!(
                        "a {site} request may not control or watch the finger: use the dashboard at http://{host}/"
                    ),
                ));
            }
        }
    }
    let json = text(header::CONTENT_TYPE)
        .and_then(|c| c.split(';').next())
        .is_some_and(|c| c.trim().eq_ignore_ascii_case("application/json"));
    if changes && path.starts_with("/api/") && !json {
        return Some(refused(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "content_type",
            format!(
                "{method} {path} needs the header Content-Type: application/json (also without a body), so that \
                 no other web site can send it"
            ),
        ));
    }
    None
}

/// The security headers of every answer. The tactile image is shown from `blob:` URLs.
const CSP: &str =
    "default-src 'self'; img-src 'self' blob:; frame-ancestors 'none'; base-uri 'none'; form-action 'self'";

/// What the guard needs: the names it answers to, and the audit log its refusals go to.
#[derive(Clone)]
pub struct Guard {
    pub hosts: Hosts,
    pub audit: crate::auth::audit::AuditLog,
    refusals: Arc<std::sync::Mutex<RefusalLines>>,
}

/// Refusals are audited, at most [`REFUSALS_PER_MINUTE`] lines a minute for one address; the
/// ones past it are counted and named in that address's next line, so that a flood of refused
/// requests can neither fill the disk nor push genuine lines out of the audit queue.
#[derive(Default)]
struct RefusalLines {
    /// Per address: the minute's start, the lines written in it, the refusals not written.
    by_address: std::collections::HashMap<String, (std::time::Instant, u32, u64)>,
}

const REFUSALS_PER_MINUTE: u32 = 10;

impl Guard {
    pub fn new(hosts: Hosts, audit: crate::auth::audit::AuditLog) -> Guard {
        Guard { hosts, audit, refusals: Arc::default() }
    }

    /// Audits the refusal of `action` from `address`, within the per-address rate.
    fn audit_refusal(&self, address: String, action: String, response: &Response) {
        let now = std::time::Instant::now();
        let unwritten = {
            let mut lines = self.refusals.lock().unwrap_or_else(|e| e.into_inner());
            if lines.by_address.len() > 10_000 {
                lines.by_address.retain(|_, (start, ..)| now.duration_since(*start).as_secs() < 60);
            }
            let entry = lines.by_address.entry(address.clone()).or_insert((now, 0, 0));
            if now.duration_since(entry.0).as_secs() >= 60 {
                (entry.0, entry.1) = (now, 0);
            }
            if entry.1 >= REFUSALS_PER_MINUTE {
                entry.2 += 1;
                return;
            }
            entry.1 += 1;
            std::mem::take(&mut entry.2)
        };
        let code = response.extensions().get::<RefusalCode>().map_or("refused", |c| c.0);
        let more = if unwritten > 0 {
            format!(" ({unwritten} more from this address, not each written)")
        } else {
            String::new()
        };
        self.audit.record(crate::auth::audit_chain::NewAudit {
            actor: "-".into(),
            role: None,
            address,
            action,
            detail: format!("refused by the same-origin checks: {code}{more}"),
            status: Some(response.status().as_u16()),
        });
    }
}

/// The error code of a refusal, for its audit line.
#[derive(Clone, Copy)]
struct RefusalCode(&'static str);

/// The middleware: refuses (and audits) what [`check`] refuses and adds the security headers to
/// every answer.
pub async fn guard(State(guard): State<Guard>, request: Request, next: Next) -> Response {
    let mut response = match check(&guard.hosts, request.method(), request.uri().path(), request.headers()) {
        Some(refusal) => {
            let address = super::access::address(&request);
            let action = format!("{} {}", request.method(), request.uri().path());
            guard.audit_refusal(address, action, &refusal);
            refusal
        }
        None => next.run(request).await,
    };
    let h = response.headers_mut();
    h.insert(header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(CSP));
    h.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(header::REFERRER_POLICY, HeaderValue::from_static("same-origin"));
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(header::HeaderName::from_static(k), HeaderValue::from_str(v).unwrap());
        }
        h
    }

    fn code(r: Option<Response>) -> Option<u16> {
        r.map(|r| r.status().as_u16())
    }

    #[test]
    fn a_host_is_ours_by_name_or_address_with_any_port() {
        let hosts = Hosts::new("0.0.0.0".parse().unwrap(), &["Finger-1.clinic.lan".into(), "[fe80::1]".into()]);
        for h in ["localhost:8080", "127.0.0.1", "[::1]:8080", "finger-1.CLINIC.lan:443", "[fe80::1]:8080"] {
            assert!(hosts.allows(h), "{h}");
        }
        for h in ["evil.example", "0.0.0.0:8080", "127.0.0.1.evil.example", "localhost.evil:8080"] {
            assert!(!hosts.allows(h), "{h}");
        }
        assert!(Hosts::new("192.168.1.20".parse().unwrap(), &[]).allows("192.168.1.20:8080"), "the bind address");
    }

    #[test]
    fn only_the_dashboards_own_origin_changes_anything() {
        let hosts = Hosts::new("127.0.0.1".parse().unwrap(), &[]);
        let post =
            |pairs: &[(&'static str, &str)]| code(check(&hosts, &Method::POST, "/api/v1/estop", &headers(pairs)));
        let json = ("content-type", "application/json");
        let host = ("host", "127.0.0.1:8080");
        assert_eq!(post(&[host, json]), None, "a script: no Origin");
        assert_eq!(post(&[host, json, ("origin", "http://127.0.0.1:8080"), ("sec-fetch-site", "same-origin")]), None);
        assert_eq!(post(&[host, ("content-type", "application/json; charset=utf-8")]), None);
        assert_eq!(post(&[host, json, ("origin", "http://evil.example")]), Some(403));
        assert_eq!(
            post(&[host, json, ("origin", "http://127.0.0.1:9999")]),
            Some(403),
            "another port is another origin"
        );
        assert_eq!(post(&[host, json, ("sec-fetch-site", "cross-site")]), Some(403));
        assert_eq!(post(&[host, json, ("sec-fetch-site", "same-site")]), Some(403));
        assert_eq!(post(&[host, ("content-type", "text/plain")]), Some(415), "a form or no-cors fetch");
        assert_eq!(post(&[host]), Some(415));
        assert_eq!(post(&[("host", "evil.example:8080"), json]), Some(421), "DNS rebinding");
        assert_eq!(post(&[json]), Some(421), "no Host at all");
        let get = |pairs: &[(&'static str, &str)]| code(check(&hosts, &Method::GET, "/api/v1/state", &headers(pairs)));
        assert_eq!(get(&[host, ("origin", "http://evil.example")]), None, "reads are for the same-origin policy");
        let ws = [host, ("upgrade", "websocket"), ("origin", "http://evil.example")];
        assert_eq!(get(&ws), Some(403), "another site's WebSocket");
        assert_eq!(get(&[host, ("upgrade", "websocket"), ("origin", "http://127.0.0.1:8080")]), None);
    }
}
