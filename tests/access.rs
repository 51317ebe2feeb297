//! Who may do what, through the real server: every route for every role (nobody, observer,
//! therapist with and without the control lease, admin), sessions (cookie, sign-out, expiry,
//! a removed account), tokens (revoked at once), the sign-in limits, the control lease between
//! two therapists, the first-run link and the audit log.

mod common;

use common::{state_is, Role, TestServer};
use reqwest::Method;
use serde_json::{json, Value};

/// A request with an optional credential (a bearer token or a session cookie), as JSON.
async fn call(s: &TestServer, who: &Who, method: Method, path: &str, body: Option<Value>) -> (u16, Value) {
    let mut req = reqwest::Client::new().request(method, s.url(path)).header("content-type", "application/json");
    req = match who {
        Who::Nobody => req,
        Who::Token(t) => req.header("authorization", format!("Bearer {t}")),
        Who::Cookie(c) => req.header("cookie", c.as_str()),
    };
    if let Some(b) = body {
        req = req.json(&b);
    }
    let r = req.send().await.unwrap();
    let code = r.status().as_u16();
    (code, r.json().await.unwrap_or(Value::Null))
}

enum Who {
    Nobody,
    Token(String),
    Cookie(String),
}

async fn sign_in(s: &TestServer, username: &str, password: &str) -> (u16, Option<String>, String, Value) {
    s.sign_in(username, password).await
}

async fn add_user(s: &TestServer, admin: &str, username: &str, role: &str) {
    let who = Who::Token(admin.into());
    let body = json!({"username": username, "role": role, "password": "a long password"});
    let (code, body) = call(s, &who, Method::POST, "/api/v1/users", Some(body)).await;
    assert_eq!(code, 201, "{body}");
}

fn code_of(v: &Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("")
}

/// What a cell of the table expects.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// Let through: whatever the route answers, it is not a 401 or 403.
    Allowed,
    Unauthenticated,
    Forbidden,
    /// 403 because another holds the control lease.
    LeaseHeld,
}

use Expect::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_for_every_role() {
    let s = common::start().await;
    let db = s.db();
    let observer = Who::Token(common::add_token(&db, Role::Observer).await);
    let holder = Who::Token(s.token.clone());
    let other = Who::Token(common::add_token(&db, Role::Therapist).await);
    let admin_token = common::add_token(&db, Role::Admin).await;
    let admin = Who::Token(admin_token.clone());
    add_user(&s, &admin_token, "victim", "observer").await;
    let (code, _) = call(&s, &holder, Method::POST, "/api/v1/lease", None).await;
    assert_eq!(code, 200, "the therapist takes the lease");

    // route, body, then what nobody / an observer / the lease holder / another therapist / an admin gets.
    type Row = (Method, &'static str, Option<Value>, [Expect; 5]);
    let read = [Unauthenticated, Allowed, Allowed, Allowed, Allowed];
    let control = [Unauthenticated, Forbidden, Allowed, LeaseHeld, LeaseHeld];
    let world = [Unauthenticated, Forbidden, Allowed, Allowed, Allowed];
    let admin_only = [Unauthenticated, Forbidden, Forbidden, Forbidden, Allowed];
    let rows: Vec<Row> = vec![
        (Method::GET, "/api/v1/state", None, read),
        (Method::GET, "/api/v1/settings", None, read),
        (Method::GET, "/api/v1/objects", None, read),
        (Method::GET, "/api/v1/patients", None, read),
        (Method::GET, "/api/v1/trials", None, read),
        (Method::GET, "/api/v1/grasps", None, read),
        (Method::GET, "/api/v1/grasps/1", None, read),
        (Method::GET, "/api/v1/grasps/1/recording", None, read),
        (Method::GET, "/api/v1/stats/objects", None, read),
        (Method::GET, "/api/v1/stats/patients", None, read),
        (Method::GET, "/api/v1/stats/sessions", None, read),
        (Method::GET, "/api/v1/trials.csv", None, read),
        (Method::GET, "/api/v1/grasps.csv", None, read),
        (Method::GET, "/api/v1/sessions", None, read),
        (Method::GET, "/api/v1/sessions/current", None, read),
        (Method::GET, "/api/v1/sessions/1", None, read),
        (Method::GET, "/api/v1/sim", None, read),
        (Method::GET, "/api/v1/lease", None, read),
        (Method::GET, "/api/v1/session", None, read),
        (Method::POST, "/api/v1/grasp/start", None, control),
        (Method::POST, "/api/v1/grasp/release", None, control),
        (Method::PUT, "/api/v1/settings", Some(json!({"force_step_ma": 40})), control),
        (Method::POST, "/api/v1/objects", Some(json!({"name": "cup"})), control),
        (Method::POST, "/api/v1/patients", Some(json!({"code": "P-001"})), control),
        (Method::POST, "/api/v1/trials", Some(json!({"outcome": "success"})), control),
        (Method::POST, "/api/v1/sessions", Some(json!({"patient_id": 1, "affected_side": "left"})), control),
        (Method::POST, "/api/v1/sessions/1/close", None, control),
        (Method::POST, "/api/v1/objects/paper-set", None, control),
        (Method::POST, "/api/v1/sim/pour", Some(json!({"grams": 1})), world),
        (Method::PUT, "/api/v1/sim/object", Some(json!({"mass_g": 200, "friction": 0.5})), world),
        (Method::PUT, "/api/v1/sim/faults", Some(json!({})), world),
        (Method::POST, "/api/v1/sim/button", Some(json!({"pressed": false})), world),
        // Stopping is always safe: the e-stop needs no session (tests/attacks.rs).
        (Method::POST, "/api/v1/estop", None, [Allowed, Allowed, Allowed, Allowed, Allowed]),
        (Method::POST, "/api/v1/grasp/release", None, control),
        (Method::GET, "/api/v1/users", None, admin_only),
        (
            Method::POST,
            "/api/v1/users",
            Some(json!({"username": "x", "role": "observer", "password": "12345678"})),
            admin_only,
        ),
        (Method::PUT, "/api/v1/users/victim/password", Some(json!({"password": "another long one"})), admin_only),
        (Method::DELETE, "/api/v1/users/x", None, admin_only),
        (Method::GET, "/api/v1/tokens", None, admin_only),
        (Method::POST, "/api/v1/tokens", Some(json!({"name": "t", "role": "observer"})), admin_only),
        (Method::DELETE, "/api/v1/tokens/t", None, admin_only),
        (Method::GET, "/api/v1/audit", None, admin_only),
        (Method::POST, "/api/v1/lease", None, [Unauthenticated, Forbidden, Allowed, LeaseHeld, LeaseHeld]),
    ];
    let callers = [
        (&Who::Nobody, "nobody"),
        (&observer, "observer"),
        (&holder, "holder"),
        (&other, "other therapist"),
        (&admin, "admin"),
    ];
    for (method, path, body, expect) in rows {
        for ((who, name), want) in callers.iter().zip(expect) {
            let (code, answer) = call(&s, who, method.clone(), path, body.clone()).await;
            let cell = format!("{method} {path} as {name}: {code} {answer}");
            match want {
                Allowed => assert!(code != 401 && code != 403 && code < 500, "{cell}"),
                Unauthenticated => assert!(code == 401 && code_of(&answer) == "unauthenticated", "{cell}"),
                Forbidden => assert!(code == 403 && code_of(&answer) == "forbidden", "{cell}"),
                LeaseHeld => {
                    assert!(code == 403 && code_of(&answer) == "lease_held", "{cell}");
                    assert!(
                        answer["error"]["message"].as_str().unwrap().contains("token:harness-"),
                        "names the holder: {cell}"
                    );
                }
            }
        }
    }
    // A token does not sign out; nobody cannot; the WebSocket needs a credential too.
    let (code, answer) = call(&s, &observer, Method::DELETE, "/api/v1/session", None).await;
    assert!(code == 400 && code_of(&answer) == "not_a_session", "{answer}");
    assert_eq!(call(&s, &Who::Nobody, Method::DELETE, "/api/v1/session", None).await.0, 401);
    let url = format!("ws://{}/api/v1/stream", s.running.addr);
    match tokio_tungstenite::connect_async(url).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status().as_u16(), 401),
        other => panic!("an anonymous WebSocket must be refused, got {:?}", other.map(|_| ())),
    }
    let mut watcher = s.viewer("").await;
    watcher.until(3.0, "telemetry for a signed-in viewer", |_| true).await;
    // The pages send nobody away to the sign-in page.
    let r = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().unwrap();
    let page = r.get(s.url("/stats")).send().await.unwrap();
    assert_eq!(page.status().as_u16(), 303);
    assert_eq!(page.headers()["location"], "/signin?next=/stats");
    let page = r.get(s.url("/signin")).send().await.unwrap();
    assert_eq!(page.status().as_u16(), 200, "the sign-in page is open");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_lives_in_the_database_until_sign_out_expiry_or_removal() {
    let s = common::start().await;
    let admin = common::add_token(&s.db(), Role::Admin).await;
    add_user(&s, &admin, "alice", "therapist").await;

    let (code, _, _, body) = sign_in(&s, "alice", "wrong password").await;
    assert!(code == 401 && code_of(&body) == "bad_credentials", "{body}");
    let (code, _, _, body) = sign_in(&s, "nobody-by-this-name", "a long password").await;
    assert!(code == 401 && code_of(&body) == "bad_credentials", "an unknown name reads the same: {body}");
    let (code, cookie, set_cookie, body) = sign_in(&s, "alice", "a long password").await;
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["role"], "therapist");
    for attribute in ["HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(set_cookie.contains(attribute), "{set_cookie}");
    }
    assert!(!set_cookie.contains("Secure"), "no Secure on plain loopback HTTP: {set_cookie}");
    let alice = Who::Cookie(cookie.clone().unwrap());
    let (code, me) = call(&s, &alice, Method::GET, "/api/v1/session", None).await;
    assert_eq!((code, me["username"].as_str(), me["via"].as_str()), (200, Some("alice"), Some("session")), "{me}");

    // A cookie session may control the finger (it takes the free lease); signing out ends both.
    assert_eq!(call(&s, &alice, Method::POST, "/api/v1/grasp/start", None).await.0, 200);
    let (_, lease) = call(&s, &alice, Method::GET, "/api/v1/lease", None).await;
    assert_eq!((lease["mine"].as_bool(), lease["holder"]["name"].as_str()), (Some(true), Some("alice")), "{lease}");
    assert_eq!(call(&s, &alice, Method::POST, "/api/v1/grasp/release", None).await.0, 200);
    let (code, _) = call(&s, &alice, Method::DELETE, "/api/v1/session", None).await;
    assert_eq!(code, 200);
    assert_eq!(call(&s, &alice, Method::GET, "/api/v1/state", None).await.0, 401, "signed out at once");
    let (_, lease) = s.get("/api/v1/lease").await;
    assert_eq!(lease["holder"], Value::Null, "signing out gives the lease back: {lease}");

    // Expiry: a session idle past [auth] session_idle_minutes is gone.
    let (_, cookie, _, _) = sign_in(&s, "alice", "a long password").await;
    let alice = Who::Cookie(cookie.unwrap());
    assert_eq!(call(&s, &alice, Method::POST, "/api/v1/lease", None).await.0, 200);
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", s.db().display())).await.unwrap();
    sqlx::query("UPDATE sessions SET last_seen_ms = last_seen_ms - 61 * 60 * 1000").execute(&pool).await.unwrap();
    let (_, lease) = s.get("/api/v1/lease").await;
    assert_eq!(lease["holder"], Value::Null, "an expired session holds no lease: {lease}");
    assert_eq!(call(&s, &alice, Method::GET, "/api/v1/state", None).await.0, 401, "expired after 60 idle minutes");

    // Removing the account ends its sessions at once; so does a new password, except the
    // session that set it.
    let (_, cookie, _, _) = sign_in(&s, "alice", "a long password").await;
    let alice = Who::Cookie(cookie.unwrap());
    let (_, cookie2, _, _) = sign_in(&s, "alice", "a long password").await;
    let alice2 = Who::Cookie(cookie2.unwrap());
    // One's own password needs the current one.
    for current in [None, Some("a wrong password")] {
        let body = json!({"password": "a new long password", "current_password": current});
        let (code, answer) = call(&s, &alice, Method::PUT, "/api/v1/users/alice/password", Some(body)).await;
        assert!(code == 422 && answer["error"]["field"] == "current_password", "{current:?}: {answer}");
    }
    let body = json!({"password": "a new long password", "current_password": "a long password"});
    let (code, answer) = call(&s, &alice, Method::PUT, "/api/v1/users/alice/password", Some(body)).await;
    assert_eq!(code, 200, "{answer}");
    assert_eq!(call(&s, &alice, Method::GET, "/api/v1/state", None).await.0, 200, "the session that set it stays");
    assert_eq!(call(&s, &alice2, Method::GET, "/api/v1/state", None).await.0, 401, "the other one ends");
    let body = json!({"password": "short", "current_password": "a new long password"});
    let (code, answer) = call(&s, &alice, Method::PUT, "/api/v1/users/alice/password", Some(body)).await;
    assert!(code == 422 && answer["error"]["field"] == "password", "{answer}");
    let (code, answer) =
        call(&s, &alice, Method::PUT, "/api/v1/users/admin/password", Some(json!({"password": "12345678"}))).await;
    assert_eq!(code, 403, "not another's: {answer}");
    let (code, _) = call(&s, &Who::Token(admin.clone()), Method::DELETE, "/api/v1/users/alice", None).await;
    assert_eq!(code, 200);
    assert_eq!(call(&s, &alice, Method::GET, "/api/v1/state", None).await.0, 401, "removed: signed out at once");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failed_sign_ins_are_limited_per_account_with_a_clear_wait() {
    let s = common::start_with(|c| {
        c.auth.max_failed_sign_ins = 3;
        c.auth.lockout_seconds = 120;
    })
    .await;
    let admin = common::add_token(&s.db(), Role::Admin).await;
    add_user(&s, &admin, "bob", "therapist").await;
    for _ in 0..3 {
        assert_eq!(sign_in(&s, "bob", "guess guess").await.0, 401);
    }
    let r = reqwest::Client::new()
        .post(s.url("/api/v1/session"))
        .header("content-type", "application/json")
        .json(&json!({"username": "bob", "password": "a long password"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 429, "locked, even with the right password");
    let wait: u64 = r.headers()["retry-after"].to_str().unwrap().parse().unwrap();
    assert!((1..=120).contains(&wait), "Retry-After {wait}");
    let body: Value = r.json().await.unwrap();
    assert_eq!(code_of(&body), "too_many_sign_ins");
    assert!(body["error"]["message"].as_str().unwrap().contains("Try again in"), "{body}");
    // The limit is the account's from this address: every failure and refusal is in the audit
    // log, as nobody's (`-`), with the account's name in the detail.
    let (_, log) = call(&s, &Who::Token(admin), Method::GET, "/api/v1/audit", None).await;
    let failed = log.as_array().unwrap().iter().filter(|e| e["detail"] == "sign-in failed for `bob`").count();
    assert_eq!(failed, 3, "{log:#}");
    let refused = &log[0];
    assert_eq!((refused["actor"].as_str(), refused["status"].as_i64()), (Some("-"), Some(429)), "{refused}");
    assert!(refused["detail"].as_str().unwrap().contains("`bob`"), "{refused}");
    assert_eq!(refused["address"], "127.0.0.1");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_therapists_share_one_lease_and_taking_over_is_explicit_and_logged() {
    let s = common::start().await;
    let admin = common::add_token(&s.db(), Role::Admin).await;
    add_user(&s, &admin, "ann", "therapist").await;
    add_user(&s, &admin, "ben", "therapist").await;
    add_user(&s, &admin, "olga", "observer").await;
    let login = |name: &'static str| {
        let s = &s;
        async move { Who::Cookie(sign_in(s, name, "a long password").await.1.unwrap()) }
    };
    let (ann, ben, olga) = (login("ann").await, login("ben").await, login("olga").await);

    assert_eq!(call(&s, &ann, Method::POST, "/api/v1/grasp/start", None).await.0, 200, "ann's start takes the lease");
    s.wait_for(5.0, "holding", |t| state_is(t, "holding") || state_is(t, "closing")).await;
    let (code, answer) = call(&s, &ben, Method::POST, "/api/v1/grasp/release", None).await;
    assert!(code == 403 && code_of(&answer) == "lease_held", "{answer}");
    assert!(answer["error"]["message"].as_str().unwrap().contains("controlled by ann"), "{answer}");
    let (code, answer) = call(&s, &ben, Method::POST, "/api/v1/lease", Some(json!({}))).await;
    assert!(code == 403 && code_of(&answer) == "lease_held", "taking needs take_over: {answer}");
    assert_eq!(call(&s, &ben, Method::DELETE, "/api/v1/lease", None).await.0, 403, "only the holder gives it back");

    // Anybody signed in stops the finger, lease or not; the holder releases (and resets).
    let (code, answer) = call(&s, &olga, Method::POST, "/api/v1/estop", None).await;
    assert_eq!(code, 200, "{answer}");
    s.wait_for(3.0, "e-stop", |t| state_is(t, "fault") && t["fault"].as_str().unwrap().contains("e-stop")).await;

    let (code, lease) = call(&s, &ben, Method::POST, "/api/v1/lease", Some(json!({"take_over": true}))).await;
    assert_eq!(code, 200, "{lease}");
    assert_eq!((lease["mine"].as_bool(), lease["holder"]["name"].as_str()), (Some(true), Some("ben")));
    let (_, seen_by_ann) = call(&s, &ann, Method::GET, "/api/v1/lease", None).await;
    assert_eq!((seen_by_ann["mine"].as_bool(), seen_by_ann["holder"]["name"].as_str()), (Some(false), Some("ben")));
    let (code, answer) = call(&s, &ann, Method::POST, "/api/v1/grasp/release", None).await;
    assert!(code == 403 && answer["error"]["message"].as_str().unwrap().contains("controlled by ben"), "{answer}");
    assert_eq!(call(&s, &ben, Method::POST, "/api/v1/grasp/release", None).await.0, 200);
    s.wait_for(3.0, "idle", |t| state_is(t, "idle")).await;
    assert_eq!(call(&s, &ben, Method::DELETE, "/api/v1/lease", None).await.0, 200);
    let (_, lease) = call(&s, &ann, Method::GET, "/api/v1/lease", None).await;
    assert_eq!(lease["holder"], Value::Null);

    let (_, log) = call(&s, &Who::Token(admin), Method::GET, "/api/v1/audit", None).await;
    let lines: Vec<String> = log
        .as_array()
        .unwrap()
        .iter()
        .rev()
        .map(|e| {
            format!(
                "{} {} {} {}",
                e["actor"].as_str().unwrap(),
                e["action"].as_str().unwrap(),
                e["status"],
                e["detail"].as_str().unwrap()
            )
        })
        .collect();
    for want in [
        "ann POST /session 200 signed in",
        "ann POST /grasp/start 200 took the free control lease; grasp #1",
        "ben POST /grasp/release 403 ",
        "olga POST /estop 200 ",
        "ben POST /lease 200 took the control lease over from ann",
        "ben POST /grasp/release 200 reset after: e-stop pressed: torque is off",
        "ben DELETE /lease 200 gave the control lease back",
    ] {
        assert!(lines.iter().any(|l| l == want), "audit has {want:?}: {lines:#?}");
    }
    assert!(log.as_array().unwrap().iter().all(|e| e["address"] == "127.0.0.1" && e["at_ms"].as_i64() > Some(0)));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_revoked_token_stops_working_at_once() {
    let s = common::start().await;
    let admin = Who::Token(common::add_token(&s.db(), Role::Admin).await);
    let (code, made) =
        call(&s, &admin, Method::POST, "/api/v1/tokens", Some(json!({"name": "ward-script", "role": "therapist"})))
            .await;
    assert_eq!(code, 201, "{made}");
    let script = Who::Token(made["token"].as_str().unwrap().to_string());
    assert_eq!(
        call(&s, &script, Method::POST, "/api/v1/grasp/start", None).await.0,
        200,
        "a script needs no lease call"
    );
    let (_, lease) = s.get("/api/v1/lease").await;
    assert_eq!(lease["holder"]["name"], "token:ward-script");
    // The last use is written in the background, so that no request waits on it.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(3);
    let listed = loop {
        let (_, tokens) = call(&s, &admin, Method::GET, "/api/v1/tokens", None).await;
        let listed = tokens.as_array().unwrap().iter().find(|t| t["name"] == "ward-script").unwrap().clone();
        if listed["last_used_ms"].is_i64() || std::time::Instant::now() > deadline {
            break listed;
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    };
    assert!(listed["last_used_ms"].is_i64() && listed.get("token").is_none(), "listed without its secret: {listed}");
    let (code, _) = call(&s, &admin, Method::DELETE, "/api/v1/tokens/ward-script", None).await;
    assert_eq!(code, 200);
    assert_eq!(call(&s, &script, Method::POST, "/api/v1/grasp/release", None).await.0, 401, "revoked at once");
    let (_, lease) = s.get("/api/v1/lease").await;
    assert_eq!(lease["holder"], Value::Null, "a revoked token holds no lease: {lease}");
    assert_eq!(s.press("/api/v1/grasp/release").await.0, 200, "so another therapist may take over");
    let (code, answer) = call(&s, &admin, Method::DELETE, "/api/v1/tokens/ward-script", None).await;
    assert!(code == 404, "{answer}");
    let (code, answer) = call(
        &s,
        &admin,
        Method::POST,
        "/api/v1/users",
        Some(json!({"username": "a b", "role": "observer", "password": "12345678"})),
    )
    .await;
    assert!(code == 422 && answer["error"]["field"] == "username", "{answer}");
    let (code, answer) = call(
        &s,
        &admin,
        Method::POST,
        "/api/v1/users",
        Some(json!({"username": "c", "role": "root", "password": "12345678"})),
    )
    .await;
    assert!(code == 422 && answer["error"]["field"] == "role", "{answer}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_first_run_link_creates_the_first_admin_once() {
    let s = common::start().await;
    let link = s.running.first_run_link.clone().expect("no account yet: a first-run link");
    assert!(link.starts_with(&format!("{}/first-run?token=", s.base)), "{link}");
    let r = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().unwrap();
    let wrong = r.get(s.url("/first-run?token=guess")).send().await.unwrap();
    assert_eq!(wrong.status().as_u16(), 410);
    let first = r.get(&link).send().await.unwrap();
    assert_eq!(first.status().as_u16(), 303);
    assert_eq!(first.headers()["location"], "/");
    let cookie = first.headers()["set-cookie"].to_str().unwrap().split(';').next().unwrap().to_string();
    let admin = Who::Cookie(cookie);
    let (code, me) = call(&s, &admin, Method::GET, "/api/v1/session", None).await;
    assert_eq!(code, 200);
    assert_eq!(
        (me["username"].as_str(), me["role"].as_str(), me["has_password"].as_bool()),
        (Some("admin"), Some("admin"), Some(false))
    );
    assert_eq!(
        call(&s, &admin, Method::POST, "/api/v1/grasp/start", None).await.0,
        200,
        "a working dashboard in one step"
    );
    let again = r.get(&link).send().await.unwrap();
    assert_eq!(again.status().as_u16(), 410, "the link works once");
    let (code, _) =
        call(&s, &admin, Method::PUT, "/api/v1/users/admin/password", Some(json!({"password": "chosen password"})))
            .await;
    assert_eq!(code, 200);
    assert_eq!(sign_in(&s, "admin", "chosen password").await.0, 200);
    let (code, answer) = call(&s, &admin, Method::DELETE, "/api/v1/users/admin", None).await;
    assert!(code == 409 && answer["error"]["message"].as_str().unwrap().contains("last admin"), "{answer}");
    let dir = s.stop().await;
    let s = common::start_in(dir, |_| {}).await;
    assert!(s.running.first_run_link.is_none(), "an account exists: no link");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_input_on_the_account_routes_gets_the_json_error() {
    let s = common::start().await;
    let admin = Who::Token(common::add_token(&s.db(), Role::Admin).await);
    let raw = |body: &'static str| {
        reqwest::Client::new().post(s.url("/api/v1/session")).header("content-type", "application/json").body(body)
    };
    for (body, want) in [
        ("{", 400),
        ("not json", 400),
        ("[]", 422),
        (r#"{"username": "a"}"#, 422),
        (r#"{"username":"a","password":"b","x":1}"#, 422),
    ] {
        let r = raw(body).send().await.unwrap();
        assert_eq!(r.status().as_u16(), want, "{body}");
        let v: Value = r.json().await.unwrap();
        assert!(v["error"]["code"].is_string(), "{v}");
    }
    let huge = format!(r#"{{"username": "a", "password": "{}"}}"#, "x".repeat(100_000));
    let r = reqwest::Client::new()
        .post(s.url("/api/v1/session"))
        .header("content-type", "application/json")
        .body(huge)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 413);
    for bad in ["Bearer ", "Bearer sf_00", "Basic YWRtaW46YWRtaW4=", "Bearer \u{7f}"] {
        let r = reqwest::Client::new().get(s.url("/api/v1/state")).header("authorization", bad).send().await;
        if let Ok(r) = r {
            assert_eq!(r.status().as_u16(), 401, "{bad:?}");
        }
    }
    let r = reqwest::Client::new()
        .get(s.url("/api/v1/state"))
        .header("cookie", "sixthfinger_session=' OR 1=1 --")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 401);
    let cases = [
        (
            Method::POST,
            "/api/v1/users",
            json!({"username": "nul\u{0}", "role": "observer", "password": "12345678"}),
            422,
            "username",
        ),
        (
            Method::POST,
            "/api/v1/users",
            json!({"username": "x".repeat(65), "role": "observer", "password": "12345678"}),
            422,
            "username",
        ),
        (
            Method::POST,
            "/api/v1/users",
            json!({"username": "ok", "role": "observer", "password": "p".repeat(257)}),
            422,
            "password",
        ),
        (
            Method::POST,
            "/api/v1/users",
            json!({"username": "ok", "role": "observer", "password": "bell\u{7}bell"}),
            422,
            "password",
        ),
        (Method::POST, "/api/v1/tokens", json!({"name": "../etc", "role": "observer"}), 422, "name"),
        (Method::PUT, "/api/v1/users/ghost/password", json!({"password": "12345678"}), 404, ""),
        (Method::POST, "/api/v1/lease", json!({"take_over": "yes"}), 422, "take_over"),
    ];
    for (method, path, body, want, field) in cases {
        let (code, answer) = call(&s, &admin, method.clone(), path, Some(body.clone())).await;
        assert_eq!(code, want, "{method} {path} {body} → {answer}");
        if !field.is_empty() {
            assert_eq!(answer["error"]["field"], field, "{answer}");
        }
    }
    for (query, want) in [("?limit=0", 422), ("?limit=abc", 400), ("?before=x", 400), ("?limit=5", 200)] {
        let (code, answer) = call(&s, &admin, Method::GET, &format!("/api/v1/audit{query}"), None).await;
        assert_eq!(code, want, "{query}: {answer}");
    }
    s.stop().await;
}
