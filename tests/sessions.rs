//! Clinic records through the real server: therapy sessions (open, close, who ran them, one at a
//! time), the grasps and trials they gather, success rates with their Wilson intervals, the
//! paper's objects in one request, and the CSV exports (parsed back, audited).

mod common;

use common::{state_is, Role, TestServer};
use serde_json::{json, Value};
use sixthfinger::domain::settings::GraspSettings;
use sixthfinger::domain::trial::{EndReason, Record};
use sixthfinger::units::Milliamps;

async fn add_patient(s: &TestServer, code: &str) -> i64 {
    let (code_, body) = s.post("/api/v1/patients", json!({"code": code})).await;
    assert_eq!(code_, 201, "{body}");
    body["id"].as_i64().unwrap()
}

async fn add_object(s: &TestServer, name: &str) -> i64 {
    let (code, body) = s.post("/api/v1/objects", json!({"name": name, "category": "test"})).await;
    assert_eq!(code, 201, "{body}");
    body["id"].as_i64().unwrap()
}

/// The harness token's name, as the records give who did something.
async fn who_am_i(s: &TestServer) -> String {
    let (code, body) = s.get("/api/v1/session").await;
    assert_eq!(code, 200, "{body}");
    format!("token:{}", body["username"].as_str().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_gathers_its_grasps_and_trials_and_names_who_ran_it() {
    let s = common::start().await;
    let me = who_am_i(&s).await;
    let patient = add_patient(&s, "P-010").await;
    let cup = add_object(&s, "cup").await;

    let (code, session) = s.post("/api/v1/sessions", json!({"patient_id": patient, "affected_side": "left"})).await;
    assert_eq!(code, 201, "{session}");
    assert_eq!(session["therapist"], me.as_str());
    assert_eq!(session["patient_code"], "P-010");
    assert!(session["ended_at_ms"].is_null(), "open: {session}");
    let id = session["id"].as_i64().unwrap();

    // A second one while it is open is refused, naming the open one.
    let other = add_patient(&s, "P-011").await;
    let (code, body) = s.post("/api/v1/sessions", json!({"patient_id": other, "affected_side": "right"})).await;
    assert_eq!(code, 409, "{body}");
    assert!(body["error"]["message"].as_str().unwrap().contains(&format!("session #{id}")), "{body}");
    // Bad input names its field.
    let (code, body) = s.post("/api/v1/sessions", json!({"patient_id": 999, "affected_side": "left"})).await;
    assert!(code == 400 || code == 422, "{code} {body}");
    let (code, body) = s.post("/api/v1/sessions", json!({"patient_id": patient, "affected_side": "up"})).await;
    assert!(code == 400 || code == 422, "{code} {body}");

    // A grasp run while it is open, and its trial, belong to it.
    let (code, body) = s.post("/api/v1/grasp/start", json!({"object_id": cup})).await;
    assert_eq!(code, 200, "{body}");
    s.wait_for(10.0, "holding", |t| state_is(t, "holding")).await;
    s.press("/api/v1/grasp/release").await;
    s.wait_for(10.0, "idle", |t| state_is(t, "idle")).await;
    // The grasp's end reaches the database through the store's queue: retry until it has.
    let deadline = std::time::Instant::now() + common::patience(10.0);
    let trial = loop {
        let (code, body) = s.post("/api/v1/trials", json!({"outcome": "success"})).await;
        if code == 201 {
            break body;
        }
        assert!(std::time::Instant::now() < deadline, "no trial could be logged: {code} {body}");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    };
    assert_eq!(trial["session_id"], id, "{trial}");
    assert_eq!(trial["patient_code"], "P-010", "the session's patient: {trial}");
    assert_eq!(trial["logged_by"], me.as_str(), "{trial}");
    let (_, grasp) = s.get(&format!("/api/v1/grasps/{}", trial["grasp_id"])).await;
    assert_eq!(grasp["session_id"], id, "{grasp}");

    let (code, closed) = s.press(&format!("/api/v1/sessions/{id}/close")).await;
    assert_eq!(code, 200, "{closed}");
    assert!(closed["ended_at_ms"].as_i64().unwrap() >= session["started_at_ms"].as_i64().unwrap());
    assert_eq!(
        (closed["grasps"].as_i64(), closed["trials"].as_i64(), closed["successes"].as_i64()),
        (Some(1), Some(1), Some(1))
    );
    let (code, body) = s.press(&format!("/api/v1/sessions/{id}/close")).await;
    assert_eq!(code, 409, "closed once: {body}");
    let (_, current) = s.get("/api/v1/sessions/current").await;
    assert!(current.is_null(), "none open: {current}");
    let (_, listed) = s.get(&format!("/api/v1/sessions?patient_id={patient}")).await;
    assert_eq!(listed.as_array().map(|a| a.len()), Some(1), "{listed}");
    let (code, _) = s.get("/api/v1/sessions/12345").await;
    assert_eq!(code, 404);

    // An observer reads the sessions but opens none.
    let observer = s.client(Role::Observer).await;
    let r = observer.get(s.url("/api/v1/sessions")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let r = observer
        .post(s.url("/api/v1/sessions"))
        .json(&json!({"patient_id": patient, "affected_side": "left"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403);
    s.stop().await;
}

/// Finished grasps written straight into the service's database (as the control thread's
/// records are), each then judged through the API.
async fn judged_grasps(s: &TestServer, object: i64, successes: usize, failures: usize, first_id: i64) {
    let store = sixthfinger::store::Store::attach(&s.db()).await.unwrap();
    for k in 0..successes + failures {
        let id = first_id + k as i64;
        let started = Record::GraspStarted {
            id,
            at_ms: 1_000 * id,
            object_id: Some(object),
            patient_id: None,
            settings: GraspSettings::default(),
            detectors: Default::default(),
        };
        store.apply(&started).await.unwrap();
        let ended = Record::GraspEnded {
            id,
            at_ms: 1_000 * id + 800,
            reason: EndReason::Released,
            peak_current: Milliamps(600),
            slip_count: 1,
        };
        store.apply(&ended).await.unwrap();
        let outcome = if k < successes { "success" } else { "failure" };
        let (code, body) = s.post("/api/v1/trials", json!({"grasp_id": id, "outcome": outcome})).await;
        assert_eq!(code, 201, "{body}");
    }
    store.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn success_rates_carry_wilson_intervals_and_the_csv_reads_back() {
    let s = common::start().await;
    let two_of_three = add_object(&s, "mug, \"tall\"").await;
    let none_of_five = add_object(&s, "=SUM(A1)").await;
    let ten_of_ten = add_object(&s, "tomato").await;
    let untried = add_object(&s, "sponge").await;
    judged_grasps(&s, two_of_three, 2, 1, 1_000).await;
    judged_grasps(&s, none_of_five, 0, 5, 2_000).await;
    judged_grasps(&s, ten_of_ten, 10, 0, 3_000).await;

    let (code, stats) = s.get("/api/v1/stats/objects").await;
    assert_eq!(code, 200, "{stats}");
    let row = |id: i64| stats.as_array().unwrap().iter().find(|r| r["object_id"] == id).unwrap().clone();
    let close = |v: &Value, x: f64| (v.as_f64().unwrap() - x).abs() < 5e-4;
    let r = row(two_of_three);
    assert_eq!((r["attempts"].as_i64(), r["successes"].as_i64(), r["failures"].as_i64()), (Some(3), Some(2), Some(1)));
    assert!(close(&r["success_rate"], 0.6667) && close(&r["ci_low"], 0.2077) && close(&r["ci_high"], 0.9385), "{r}");
    let r = row(none_of_five);
    assert!(close(&r["success_rate"], 0.0) && close(&r["ci_low"], 0.0) && close(&r["ci_high"], 0.4345), "{r}");
    let r = row(ten_of_ten);
    assert!(close(&r["success_rate"], 1.0) && close(&r["ci_low"], 0.7225) && close(&r["ci_high"], 1.0), "{r}");
    let r = row(untried);
    assert!(
        r["attempts"] == 0 && r["success_rate"].is_null() && r["ci_low"].is_null() && r["ci_high"].is_null(),
        "{r}"
    );

    // The trials as CSV: a header and a row per trial, equal to the JSON records.
    let r = s.http.get(s.url("/api/v1/trials.csv")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.headers()["content-type"].to_str().unwrap().starts_with("text/csv"));
    assert!(r.headers()["content-disposition"].to_str().unwrap().contains("attachment"));
    let rows = parse_csv(&r.text().await.unwrap());
    assert_eq!(rows[0], sixthfinger::store::export::TRIAL_COLUMNS.map(String::from).to_vec());
    assert_eq!(rows.len(), 1 + 18, "a row per trial");
    let (_, trials) = s.get("/api/v1/trials?limit=100").await;
    let col = |name: &str| rows[0].iter().position(|c| c == name).unwrap();
    for row in &rows[1..] {
        let id: i64 = row[col("trial_id")].parse().unwrap();
        let json = trials.as_array().unwrap().iter().find(|t| t["id"] == id).unwrap();
        assert_eq!(row[col("grasp_id")], json["grasp_id"].to_string());
        assert_eq!(row[col("outcome")], json["outcome"].as_str().unwrap());
        assert_eq!(row[col("duration_ms")], "800");
        let name = json["object_name"].as_str().unwrap();
        // A name a spreadsheet would run as a formula comes back defused.
        let expected = if name.starts_with('=') { format!("'{name}") } else { name.to_string() };
        assert_eq!(row[col("object")], expected);
        assert!(row[col("logged_by")].starts_with("token:harness-"), "{row:?}");
        assert!(row[col("started_at")].ends_with('Z'), "{row:?}");
    }

    let r = s.http.get(s.url("/api/v1/grasps.csv")).send().await.unwrap();
    let rows = parse_csv(&r.text().await.unwrap());
    assert_eq!(rows[0], sixthfinger::store::export::GRASP_COLUMNS.map(String::from).to_vec());
    assert_eq!(rows.len(), 1 + 18);

    // Each export is an audited read.
    let admin = s.client(Role::Admin).await;
    let audit: Value = admin.get(s.url("/api/v1/audit?limit=50")).send().await.unwrap().json().await.unwrap();
    let details: Vec<&str> = audit.as_array().unwrap().iter().filter_map(|l| l["detail"].as_str()).collect();
    assert!(details.iter().any(|d| d.contains("exported 18 trials as CSV")), "{details:?}");
    assert!(details.iter().any(|d| d.contains("exported 18 grasps as CSV")), "{details:?}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_papers_nine_objects_come_in_one_request_once() {
    let s = common::start().await;
    add_object(&s, "Apple").await;
    let (code, added) = s.press("/api/v1/objects/paper-set").await;
    assert_eq!(code, 201, "{added}");
    let names: Vec<&str> = added.as_array().unwrap().iter().map(|o| o["name"].as_str().unwrap()).collect();
    assert_eq!(names.len(), 8, "the apple was there already: {names:?}");
    assert!(names.contains(&"jam jar") && !names.contains(&"apple"), "{names:?}");
    let (_, objects) = s.get("/api/v1/objects").await;
    let orange = objects.as_array().unwrap().iter().find(|o| o["name"] == "orange").unwrap();
    assert_eq!((orange["category"].as_str(), orange["ycb_id"].as_str()), (Some("fruit"), Some("017_orange")));
    let (_, again) = s.press("/api/v1/objects/paper-set").await;
    assert_eq!(again.as_array().map(|a| a.len()), Some(0), "nothing twice: {again}");
    s.stop().await;
}

/// RFC 4180 CSV: quoted fields with doubled quotes, CRLF line ends.
fn parse_csv(text: &str) -> Vec<Vec<String>> {
    let (mut rows, mut row, mut field) = (Vec::new(), Vec::new(), String::new());
    let (mut quoted, mut chars) = (false, text.chars().peekable());
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            (true, '"') => quoted = false,
            (true, c) => field.push(c),
            (false, '"') => quoted = true,
            (false, ',') => row.push(std::mem::take(&mut field)),
            (false, '\r') => {}
            (false, '\n') => {
                row.push(std::mem::take(&mut field));
                rows.push(std::mem::take(&mut row));
            }
            (false, c) => field.push(c),
        }
    }
    rows
}
