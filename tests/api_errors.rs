//! Every malformed or impossible request gets a 4xx JSON error that says what is wrong and, where
//! a field is at fault, names it.

mod common;

use serde_json::{json, Value};

fn error_of(body: &Value) -> (&str, Option<&str>) {
    let e = &body["error"];
    (e["message"].as_str().expect("error.message"), e["field"].as_str())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn settings_are_validated_field_by_field_and_kept() {
    let s = common::start().await;
    let cases = [
        (json!({"force_step_ma": 0}), "force_step_ma"),
        (json!({"force_step_ma": "lots"}), "force_step_ma"),
        (json!({"max_current_ma": 99999}), "max_current_ma"),
        (json!({"initial_current_ma": 1800}), "initial_current_ma"),
        (json!({"slip_threshold": 1.5}), "slip_threshold"),
        (json!({"force_stepp": 10}), "force_stepp"),
    ];
    for (body, field) in cases {
        let (code, answer) = s.put("/api/v1/settings", body.clone()).await;
        assert_eq!(code, 422, "{body} → {answer}");
        let (message, named) = error_of(&answer);
        assert_eq!(named, Some(field), "{body} → {message}");
    }
    let (code, answer) = s.put("/api/v1/settings", json!({"force_step_ma": 80, "refractory_ms": 200})).await;
    assert_eq!(code, 200, "{answer}");
    assert_eq!(answer["force_step_ma"], 80);
    let (_, read) = s.get("/api/v1/settings").await;
    assert_eq!(read, answer, "GET returns what PUT set");
    assert_eq!(s.state().await["settings"]["force_step_ma"], 80, "the control thread runs with it");

    // Settings survive a restart on the same database.
    let dir = s.stop().await;
    let s = common::start_in(dir, |_| {}).await;
    let (_, read) = s.get("/api/v1/settings").await;
    assert_eq!(read["force_step_ma"], 80);
    assert_eq!(read["refractory_ms"], 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_impossible_requests() {
    let s = common::start().await;
    let raw = s
        .http
        .post(s.url("/api/v1/objects"))
        .header("content-type", "application/json")
        .body("{not json")
        .send()
        .await
        .unwrap();
    assert_eq!(raw.status().as_u16(), 400);
    let body: Value = raw.json().await.unwrap();
    assert!(body["error"]["message"].is_string(), "{body}");

    let (code, body) = s.post("/api/v1/objects", json!({"name": "  "})).await;
    assert_eq!((code, error_of(&body).1), (422, Some("name")), "{body}");
    let (code, _) = s.post("/api/v1/objects", json!({"name": "mug"})).await;
    assert_eq!(code, 201);
    let (code, body) = s.post("/api/v1/objects", json!({"name": "mug"})).await;
    assert_eq!((code, error_of(&body).1), (409, Some("name")), "duplicate name: {body}");
    let (code, body) = s.post("/api/v1/objects", json!({"name": "brick", "mass_g": -3})).await;
    assert_eq!((code, error_of(&body).1), (422, Some("mass_g")), "{body}");

    let (code, body) = s.post("/api/v1/grasp/start", json!({"object_id": 999})).await;
    assert_eq!((code, error_of(&body).1), (422, Some("object_id")), "{body}");
    let (code, body) = s.post("/api/v1/grasp/start", json!({"objectid": 1})).await;
    assert_eq!((code, error_of(&body).1), (422, Some("objectid")), "{body}");

    let (code, body) = s.post("/api/v1/trials", json!({"outcome": "success"})).await;
    assert_eq!(code, 409, "no grasp to log yet: {body}");
    assert!(error_of(&body).0.contains("run and release a grasp first"));
    let (code, body) = s.post("/api/v1/trials", json!({"outcome": "maybe"})).await;
    assert_eq!((code, error_of(&body).1), (422, Some("outcome")), "the field, not its value: {body}");

    let (code, body) = s.post("/api/v1/sim/pour", json!({"grams": 1e9})).await;
    assert_eq!((code, error_of(&body).1), (422, Some("grams")), "{body}");
    let (code, body) = s.get("/api/v1/nope").await;
    assert_eq!(code, 404, "{body}");
    let (code, body) = s.get("/api/v1/grasps/12345").await;
    assert_eq!(code, 404, "{body}");
    s.stop().await;
}

/// Every rejection — of the path, the query, the method, the route — is the same JSON error.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_rejection_is_the_json_error_naming_its_field() {
    let s = common::start().await;
    let cases = [
        (reqwest::Method::GET, "/api/v1/grasps/abc", 400, Some("id")),
        (reqwest::Method::GET, "/api/v1/grasps/abc/recording", 400, Some("id")),
        (reqwest::Method::GET, "/api/v1/grasps?limit=x", 400, Some("limit")),
        (reqwest::Method::GET, "/api/v1/trials?limit=-", 400, Some("limit")),
        (reqwest::Method::GET, "/api/v1/trials?limit=0", 422, Some("limit")),
        (reqwest::Method::GET, "/api/v1/stream?fps=-1", 400, Some("fps")),
        (reqwest::Method::GET, "/api/v1/stream", 400, None),
        (reqwest::Method::DELETE, "/api/v1/state", 405, None),
        (reqwest::Method::GET, "/api/v1/grasp/start", 405, None),
        (reqwest::Method::PATCH, "/api/v1/settings", 405, None),
        (reqwest::Method::GET, "/api/v1/nope", 404, None),
        (reqwest::Method::GET, "/api/v2/state", 404, None),
        (reqwest::Method::GET, "/api", 404, None),
    ];
    for (method, path, status, field) in cases {
        let r = s
            .http
            .request(method.clone(), s.url(path))
            .header("content-type", "application/json")
            .send()
            .await
            .unwrap();
        let code = r.status().as_u16();
        let kind = r.headers().get("content-type").map(|v| v.to_str().unwrap().to_string());
        let body: Value = r.json().await.unwrap_or(Value::Null);
        assert_eq!(code, status, "{method} {path}: {body}");
        assert_eq!(kind.as_deref(), Some("application/json"), "{method} {path}");
        let (message, named) = error_of(&body);
        assert!(!message.is_empty(), "{method} {path}: {body}");
        assert_eq!(named, field, "{method} {path}: {body}");
    }
    let (_, body) = s.send(reqwest::Method::DELETE, "/api/v1/state", None).await;
    assert!(error_of(&body).0.contains("/api/v1/state does not take DELETE"), "the whole path: {body}");
    let (code, body) = s.post("/api/v1/grasp/start", json!({"object_id": "abc"})).await;
    assert_eq!((code, error_of(&body).1), (422, Some("object_id")), "{body}");
    // A body that is not JSON is a bad request on every route, whichever way it is parsed.
    for path in ["/api/v1/grasp/start", "/api/v1/settings"] {
        let method = if path.ends_with("settings") { reqwest::Method::PUT } else { reqwest::Method::POST };
        let r = s
            .http
            .request(method, s.url(path))
            .header("content-type", "application/json")
            .body("{")
            .send()
            .await
            .unwrap();
        let code = r.status().as_u16();
        let body: serde_json::Value = r.json().await.unwrap();
        assert_eq!(code, 400, "{path}: {body}");
        assert!(!error_of(&body).0.is_empty(), "{path}: {body}");
    }
    s.stop().await;
}

/// Text is what it says: codes, not names; no control characters; one spelling of each name.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stored_text_is_normalised_capped_and_patient_codes_are_codes() {
    let s = common::start().await;
    let long = "n".repeat(2001);
    let cases = [
        ("/api/v1/patients", json!({"code": "Jane Doe\u{0}"}), "code"),
        ("/api/v1/patients", json!({"code": "Jane Doe"}), "code"),
        ("/api/v1/patients", json!({"code": "P-1", "notes": long}), "notes"),
        ("/api/v1/patients", json!({"code": "P-1", "notes": "ok\u{1b}[31m"}), "notes"),
        ("/api/v1/objects", json!({"name": "cup\u{7}"}), "name"),
        ("/api/v1/objects", json!({"name": "cup\nmug"}), "name"),
        ("/api/v1/objects", json!({"name": "x".repeat(101)}), "name"),
        ("/api/v1/objects", json!({"name": "cup", "notes": long}), "notes"),
    ];
    for (path, body, field) in cases {
        let (code, answer) = s.post(path, body.clone()).await;
        assert_eq!((code, error_of(&answer).1), (422, Some(field)), "{body} → {answer}");
    }
    let (code, body) = s.post("/api/v1/patients", json!({"code": "P-017", "notes": "left hand\nweek 3"})).await;
    assert_eq!(code, 201, "{body}");
    assert_eq!(body["notes"], "left hand\nweek 3");
    let (code, body) = s.post("/api/v1/objects", json!({"name": "Tasse\u{0301}"})).await;
    assert_eq!((code, body["name"].as_str()), (201, Some("Tass\u{e9}")), "stored as NFC: {body}");
    let (code, body) = s.post("/api/v1/objects", json!({"name": "Tass\u{e9}"})).await;
    assert_eq!((code, error_of(&body).1), (409, Some("name")), "the same name, however it was typed: {body}");
    let (_, patients) = s.get("/api/v1/patients").await;
    assert_eq!(patients.as_array().map(Vec::len), Some(1), "nothing refused was stored: {patients}");
    s.stop().await;
}

/// A change that makes the finger safer does not wait on the disk; one that lets it grip harder
/// does, so that what the finger runs with survives a restart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_safer_setting_takes_effect_even_when_the_database_cannot_keep_it() {
    use sqlx::ConnectOptions;
    let s = common::start().await;
    // Another process holds the database's write lock (a stuck backup, a full disk).
    let mut lock = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(s.dir.path().join("sixthfinger.db"))
        .connect()
        .await
        .unwrap();
    sqlx::query("BEGIN EXCLUSIVE").execute(&mut lock).await.unwrap();
    let (code, body) = s.put("/api/v1/settings", json!({"max_current_ma": 900})).await;
    assert_eq!(code, 500, "{body}");
    let (message, _) = error_of(&body);
    assert!(message.contains("in force") && message.contains("lost at a restart"), "{message}");
    assert_eq!(s.state().await["settings"]["max_current_ma"], 900, "the lower cap applies at once");
    let (code, body) = s.put("/api/v1/settings", json!({"max_current_ma": 1400})).await;
    assert_eq!(code, 500, "{body}");
    assert_eq!(s.state().await["settings"]["max_current_ma"], 900, "a higher cap waits until it is saved");
    sqlx::query("ROLLBACK").execute(&mut lock).await.unwrap();
    drop(lock);
    let (code, body) = s.put("/api/v1/settings", json!({"max_current_ma": 1000})).await;
    assert_eq!(code, 200, "{body}");
    let dir = s.stop().await;
    let s = common::start_in(dir, |_| {}).await;
    assert_eq!(s.get("/api/v1/settings").await.1["max_current_ma"], 1000, "saved once the disk was back");
    s.stop().await;
}
