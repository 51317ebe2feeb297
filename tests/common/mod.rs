//! Shared harness of the integration tests: a real server on an ephemeral loopback port with its
//! database in a fresh temporary folder, an HTTP client and a WebSocket viewer.
#![allow(dead_code)]

use futures_util::StreamExt;
use serde_json::Value;
use sixthfinger::app::Running;
pub use sixthfinger::auth::Role;
use sixthfinger::config::Config;
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;

/// How long to wait for something that must happen: `secs` (what it takes on a quiet machine,
/// with room to spare) times this. A deadline here says "eventually", not "this fast" (speed is
/// measured in the benchmarks), and a loaded 2-core CI host runs the debug build several times
/// slower than a quiet one. A wait that succeeds ends when it does; only a failure waits longer.
pub const PATIENCE: f64 = 3.0;

/// `secs` of a quiet machine, with [`PATIENCE`].
pub fn patience(secs: f64) -> Duration {
    Duration::from_secs_f64(secs * PATIENCE)
}

/// Runs `sixthfinger ARGS` in `cwd` until it exits, which it must within `patience(10.0)` (a
/// service that starts where it should refuse is killed and fails the test): whether it
/// succeeded, what it printed, and how long it took in seconds.
pub fn run_to_exit(args: &[&str], cwd: &std::path::Path) -> (bool, String, f64) {
    use std::process::{Command, Stdio};
    let started = std::time::Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(args)
        .current_dir(cwd)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = started + patience(10.0);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            panic!("sixthfinger {args:?} was still running after {:?}: it started", patience(10.0));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (status.success(), text, started.elapsed().as_secs_f64())
}

pub struct TestServer {
    pub running: Running,
    pub base: String,
    /// A client that sends `token` with every request.
    pub http: reqwest::Client,
    /// A therapist's API token: the harness's own credential.
    pub token: String,
    pub dir: tempfile::TempDir,
}

/// A server with the default (simulated) configuration, changed by `tweak`.
pub async fn start_with(tweak: impl FnOnce(&mut Config)) -> TestServer {
    let dir = tempfile::tempdir().unwrap();
    start_in(dir, tweak).await
}

pub async fn start() -> TestServer {
    start_with(|_| {}).await
}

/// A server whose data lives in `dir` (to restart on the same database).
pub async fn start_in(dir: tempfile::TempDir, tweak: impl FnOnce(&mut Config)) -> TestServer {
    let mut config = Config::default();
    config.server.bind = "127.0.0.1:0".parse().unwrap();
    config.server.data_dir = dir.path().to_path_buf();
    // The live tests hold the simulator's 200 g cup steadily until they pour into it, so they
    // grip at 500 mA with fixed steps; the shipped defaults, gentler, are the closed-loop
    // evaluation's (tests/closed_loop.rs).
    config.grasp.initial_current_ma = sixthfinger::units::Milliamps(500);
    config.grasp.force_policy = sixthfinger::control::force::StepRule::Fixed;
    tweak(&mut config);
    let db = config.database_path();
    let running = sixthfinger::app::start(config).await.expect("server starts");
    let base = format!("http://{}", running.addr);
    let token = add_token(&db, Role::Therapist).await;
    TestServer { running, base, http: client_with(&token), token, dir }
}

/// A new API token of `role` in the database at `db`, as `sixthfinger token add` makes one.
pub async fn add_token(db: &std::path::Path, role: Role) -> String {
    let store = sixthfinger::store::Store::attach(db).await.expect("the database opens");
    let name = format!("harness-{}", &sixthfinger::auth::new_secret("")[..12]);
    let token = sixthfinger::auth::Accounts::of(&store)
        .add_token(&name, role, "cli:harness", None)
        .await
        .expect("a token is added");
    store.close().await;
    token
}

/// An HTTP client that sends `token` with every request.
pub fn client_with(token: &str) -> reqwest::Client {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(reqwest::header::AUTHORIZATION, format!("Bearer {token}").parse().unwrap());
    reqwest::Client::builder().default_headers(headers).build().unwrap()
}

impl TestServer {
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn get(&self, path: &str) -> (u16, Value) {
        let r = self.http.get(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    /// A request as the dashboard's script sends it: JSON, also without a body.
    pub async fn send(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> (u16, Value) {
        let mut req = self.http.request(method, self.url(path)).header("content-type", "application/json");
        if let Some(b) = body {
            req = req.json(&b);
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn post(&self, path: &str, body: Value) -> (u16, Value) {
        self.send(reqwest::Method::POST, path, Some(body)).await
    }

    pub async fn put(&self, path: &str, body: Value) -> (u16, Value) {
        self.send(reqwest::Method::PUT, path, Some(body)).await
    }

    /// A POST without a body.
    pub async fn press(&self, path: &str) -> (u16, Value) {
        self.send(reqwest::Method::POST, path, None).await
    }

    pub async fn state(&self) -> Value {
        self.get("/api/v1/state").await.1
    }

    /// Polls `/state` until `pred` holds; panics with the last state after `secs`.
    pub async fn wait_for(&self, secs: f64, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let deadline = tokio::time::Instant::now() + patience(secs);
        loop {
            let s = self.state().await;
            if pred(&s) {
                return s;
            }
            if tokio::time::Instant::now() > deadline {
                panic!("timed out waiting for {what}; last state: {s:#}");
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// The database file of this server.
    pub fn db(&self) -> std::path::PathBuf {
        self.dir.path().join("sixthfinger.db")
    }

    /// A client with a new token of `role`.
    pub async fn client(&self, role: Role) -> reqwest::Client {
        client_with(&add_token(&self.db(), role).await)
    }

    /// Signs in with a password, as the sign-in page does: the status, the session cookie
    /// (`name=value`) where one was set, the whole `Set-Cookie` header and the answer.
    pub async fn sign_in(&self, username: &str, password: &str) -> (u16, Option<String>, String, Value) {
        let r = reqwest::Client::new()
            .post(self.url("/api/v1/session"))
            .header("content-type", "application/json")
            .json(&serde_json::json!({"username": username, "password": password}))
            .send()
            .await
            .unwrap();
        let code = r.status().as_u16();
        let set_cookie = r.headers().get("set-cookie").map(|v| v.to_str().unwrap().to_string()).unwrap_or_default();
        let cookie = set_cookie.split(';').next().filter(|c| c.contains('=')).map(String::from);
        (code, cookie, set_cookie, r.json().await.unwrap_or(Value::Null))
    }

    /// A client signed in as `username`, sending its session cookie with every request.
    pub async fn signed_in_client(&self, username: &str, password: &str) -> reqwest::Client {
        let (code, cookie, _, body) = self.sign_in(username, password).await;
        assert_eq!(code, 200, "{username} signs in: {body}");
        let mut headers = reqwest::header::HeaderMap::new();
        headers.insert(reqwest::header::COOKIE, cookie.unwrap().parse().unwrap());
        reqwest::Client::builder().default_headers(headers).build().unwrap()
    }

    /// The stream's WebSocket request with the harness's token.
    pub fn stream_request(&self, query: &str) -> tokio_tungstenite::tungstenite::handshake::client::Request {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let mut r = format!("ws://{}/api/v1/stream{query}", self.running.addr).into_client_request().unwrap();
        r.headers_mut().insert("authorization", format!("Bearer {}", self.token).parse().unwrap());
        r
    }

    pub async fn viewer(&self, query: &str) -> Viewer {
        let (ws, _) = tokio_tungstenite::connect_async(self.stream_request(query)).await.expect("websocket connects");
        Viewer { ws, frames: 0, events: Vec::new() }
    }

    pub async fn stop(self) -> tempfile::TempDir {
        self.running.stop().await.expect("clean shutdown");
        self.dir
    }
}

pub struct Viewer {
    pub ws: tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    /// Binary (JPEG) frames received so far.
    pub frames: usize,
    /// Event messages received so far.
    pub events: Vec<Value>,
}

impl Viewer {
    /// Reads messages until a telemetry message satisfies `pred`; returns it.
    pub async fn until(&mut self, secs: f64, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let deadline = tokio::time::Instant::now() + patience(secs);
        let mut last = Value::Null;
        loop {
            let msg = match tokio::time::timeout_at(deadline, self.ws.next()).await {
                Ok(Some(Ok(m))) => m,
                Ok(other) => panic!("stream ended while waiting for {what}: {other:?}"),
                Err(_) => panic!("timed out waiting for {what}; last telemetry: {last:#}"),
            };
            match msg {
                Message::Binary(b) => {
                    assert_eq!(&b[..2], &[0xFF, 0xD8], "binary messages are JPEG images");
                    self.frames += 1;
                }
                Message::Text(t) => {
                    let v: Value = serde_json::from_str(&t).expect("text messages are JSON");
                    match v["type"].as_str() {
                        Some("telemetry") => {
                            if pred(&v) {
                                return v;
                            }
                            last = v;
                        }
                        Some("event") => self.events.push(v["event"].clone()),
                        other => panic!("unknown message type {other:?}"),
                    }
                }
                _ => {}
            }
        }
    }

    /// Reads everything for `secs` seconds.
    pub async fn drain(&mut self, secs: f64) {
        let end = tokio::time::Instant::now() + Duration::from_secs_f64(secs);
        let _ = tokio::time::timeout_at(end, self.until(secs + 1.0, "nothing", |_| false)).await;
    }

    /// Reads until an event of `kind` has arrived (or had already).
    pub async fn until_event(&mut self, secs: f64, kind: &str) {
        let deadline = tokio::time::Instant::now() + patience(secs);
        while !self.has_event(kind) {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now()).as_secs_f64();
            assert!(left > 0.0, "no {kind} event within {secs} s ×{PATIENCE}; events: {:?}", self.events);
            let _ = tokio::time::timeout(Duration::from_millis(50), self.until(left, kind, |_| false)).await;
        }
    }

    pub fn has_event(&self, kind: &str) -> bool {
        self.events.iter().any(|e| e["kind"] == kind)
    }
}

pub fn state_is(v: &Value, s: &str) -> bool {
    v["state"] == s
}
