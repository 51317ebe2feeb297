//! Attacks from the clinic LAN, each tried against the running service: what an attacker who can
//! reach the port, or holds an account of their own, would try first. Each test fails against a
//! service without the rule it names (docs/access.md).

mod common;

use serde_json::Value;
use sixthfinger::auth::Role;
use sixthfinger::config::ServoKind;
use sixthfinger::servo::mx64::TendonRange;
use sixthfinger::sim::button::NAME as VIRTUAL_BUTTON;
use sixthfinger::sim::{mx64::VirtualMx64, pty::PtyServo, Config as SimConfig, Sim};

/// The README's bring-up step: a real MX-64 (here a virtual one on a pty that the test owns, so
/// that nothing the service drives is simulated) with the default simulated sensor. A second
/// therapist, without the lease, must not be able to press the simulator's button, pour or load
/// the object: each would move the real finger.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulated_world_cannot_move_a_real_finger() {
    let sim = Sim::new(&SimConfig::default(), std::time::Instant::now());
    let servo = PtyServo::spawn(VirtualMx64::new(sim.clone(), 1, TendonRange::default()), sim).unwrap();
    let port = servo.path().to_string_lossy().into_owned();
    // A real finger's button is named by its USB id or path: "auto" would take any device that
    // reports the key, a stranger's presenter or macro pad included.
    let mut auto = sixthfinger::config::Config::default();
    (auto.hardware.servo, auto.servo.port) = (ServoKind::Mx64, port.clone());
    let e = auto.validate().unwrap_err().to_string();
    assert!(e.contains("trigger.device") && e.contains("USB id") && e.contains("sixthfinger devices"), "{e}");
    let s = common::start_with(move |c| {
        c.hardware.servo = ServoKind::Mx64;
        c.servo.port = port;
        c.trigger.device = "/dev/input/by-path/pci-0000:00:14.0-usb-0:9:1.0-event-kbd".into();
    })
    .await;
    let t = s.wait_for(3.0, "frames", |t| t["frame_seq"].as_u64() > Some(2)).await;
    assert!(t["servo"].as_str().unwrap().starts_with("mx64"), "{t}");
    // The button is the configured input device (`auto`, none plugged in here), not the simulator's.
    let detail = t["button"]["detail"].as_str().unwrap();
    assert!(!t["button"]["connected"].as_bool().unwrap() && !detail.contains(VIRTUAL_BUTTON), "{t}");
    let stranger = s.client(Role::Therapist).await;
    for (method, path, body) in [
        (reqwest::Method::POST, "/api/v1/sim/button", serde_json::json!({"pressed": true})),
        (reqwest::Method::POST, "/api/v1/sim/button", serde_json::json!({"pressed": false})),
        (reqwest::Method::POST, "/api/v1/sim/pour", serde_json::json!({"grams": 200})),
        (reqwest::Method::PUT, "/api/v1/sim/object", serde_json::json!({"mass_g": 900, "friction": 0.2})),
        (reqwest::Method::PUT, "/api/v1/sim/faults", serde_json::json!({"servo_silent": true})),
    ] {
        let r = stranger.request(method.clone(), s.url(path)).json(&body).send().await.unwrap();
        let code = r.status().as_u16();
        let answer: serde_json::Value = r.json().await.unwrap();
        assert_eq!(code, 404, "{method} {path}: {answer}");
        assert_eq!(answer["error"]["code"], "not_simulated", "{method} {path}: {answer}");
        assert!(answer["error"]["message"].as_str().unwrap().contains("hardware.servo = \"sim\""), "{answer}");
    }
    let t = s.state().await;
    assert_eq!((t["state"].as_str(), t["grasp_id"].as_i64()), (Some("idle"), None), "nothing started: {t}");
    let page = s.http.get(s.url("/")).send().await.unwrap().text().await.unwrap();
    assert!(!page.contains("Pour water"), "no simulator panel where a real finger moves");
    s.stop().await;
    drop(servo);
}

/// A sign-in attempt from the local address `from` (another loopback address stands for another
/// PC on the LAN): the status and the answer.
async fn sign_in_from(s: &common::TestServer, from: &str, username: &str, password: &str) -> (u16, Value) {
    let client = reqwest::Client::builder().local_address(from.parse::<std::net::IpAddr>().unwrap()).build().unwrap();
    let r = client
        .post(s.url("/api/v1/session"))
        .json(&serde_json::json!({"username": username, "password": password}))
        .send()
        .await
        .unwrap();
    let code = r.status().as_u16();
    (code, r.json().await.unwrap_or(Value::Null))
}

async fn add_user(s: &common::TestServer, username: &str) {
    let admin = common::client_with(&common::add_token(&s.db(), Role::Admin).await);
    let body = serde_json::json!({"username": username, "role": "therapist", "password": "a long password"});
    let r = admin.post(s.url("/api/v1/users")).json(&body).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
}

/// The audit log, newest first, once it holds at least `n` lines.
async fn audit(s: &common::TestServer, n: usize) -> Vec<Value> {
    let admin = common::client_with(&common::add_token(&s.db(), Role::Admin).await);
    let deadline = std::time::Instant::now() + common::patience(5.0);
    loop {
        let log: Value = admin.get(s.url("/api/v1/audit")).send().await.unwrap().json().await.unwrap();
        let lines = log.as_array().cloned().unwrap_or_default();
        if lines.len() >= n || std::time::Instant::now() > deadline {
            return lines;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_passwords_from_another_pc_do_not_lock_the_owner_out() {
    let s = common::start().await;
    add_user(&s, "alice").await;
    assert_eq!(sign_in_from(&s, "127.0.0.1", "alice", "a long password").await.0, 200, "alice's own PC");
    let mut refused = 0;
    for _ in 0..12 {
        let (code, answer) = sign_in_from(&s, "127.0.0.2", "alice", "guess guess").await;
        assert!(code == 401 || code == 429, "{code}: {answer}");
        refused += usize::from(code == 429);
    }
    assert!(refused > 0, "the attacker's PC is refused after its failures");
    let (code, answer) = sign_in_from(&s, "127.0.0.1", "alice", "a long password").await;
    assert_eq!(code, 200, "alice's right password from her own PC is not refused: {answer}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forty_guesses_at_once_are_counted_before_they_are_checked() {
    let s = std::sync::Arc::new(common::start().await);
    add_user(&s, "alice").await;
    let guesses: Vec<_> = (0..40)
        .map(|i| {
            let s = s.clone();
            tokio::spawn(async move { sign_in_from(&s, "127.0.0.3", "alice", &format!("guess number {i}")).await.0 })
        })
        .collect();
    let mut codes = Vec::new();
    for g in guesses {
        codes.push(g.await.unwrap());
    }
    let checked = codes.iter().filter(|c| **c == 401).count();
    assert!(checked <= 5, "at most the limit's 5 guesses are checked, not {checked}: {codes:?}");
    assert!(codes.iter().all(|c| [401, 429, 503].contains(c)), "{codes:?}");
    std::sync::Arc::into_inner(s).expect("the guesses are done").stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_sign_in_cannot_forge_an_actor_nor_store_what_was_typed() {
    let s = common::start().await;
    let long = "x".repeat(60_000);
    for name in ["token:ward-script", "Tr0ub4dor&3", &long] {
        assert_eq!(
            sign_in_from(&s, "127.0.0.1", name, "a long password").await.0,
            401,
            "{}",
            &name[..10.min(name.len())]
        );
    }
    let log = audit(&s, 3).await;
    let failed: Vec<&Value> = log.iter().filter(|e| e["action"] == "POST /session").collect();
    assert_eq!(failed.len(), 3, "{log:?}");
    for line in failed {
        assert_eq!(line["actor"], "-", "a failed sign-in is nobody's: {line}");
        let text = line.to_string();
        assert!(text.len() < 600, "a short line, not {} bytes", text.len());
        for typed in ["token:ward-script", "Tr0ub4dor&3", "xxxxxxxxxx"] {
            assert!(!text.contains(typed), "what was typed is not stored: {line}");
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_e_stop_stops_without_a_session_and_is_audited_afterwards() {
    let s = common::start().await;
    let (_, body) = s.press("/api/v1/grasp/start").await;
    assert!(body["grasp_id"].is_i64(), "{body}");
    // The bedside page's session ended (a password change elsewhere, an expiry): its cookie is
    // stale, or it has none at all. Its E-STOP still stops the finger.
    for cookie in [None, Some("sixthfinger_session=ended-long-ago")] {
        let mut request =
            reqwest::Client::new().post(s.url("/api/v1/estop")).header("content-type", "application/json");
        if let Some(c) = cookie {
            request = request.header("cookie", c);
        }
        let r = request.send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200, "cookie {cookie:?}: {}", r.text().await.unwrap());
    }
    let t = s.wait_for(3.0, "stopped", |t| common::state_is(t, "fault")).await;
    assert!(t["fault"].as_str().unwrap().contains("e-stop"), "{t}");
    let log = audit(&s, 3).await;
    let stops: Vec<&Value> = log.iter().filter(|e| e["action"] == "POST /estop").collect();
    assert_eq!(stops.len(), 2, "both presses are audited: {log:?}");
    for line in stops {
        assert_eq!((line["actor"].as_str(), line["status"].as_i64()), (Some("unknown (not signed in)"), Some(200)));
    }
    // A page from another site still cannot press it: the same-origin checks come first.
    let r = reqwest::Client::new().post(s.url("/api/v1/estop")).header("content-type", "text/plain").send().await;
    assert_eq!(r.unwrap().status().as_u16(), 415);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_redirect_after_sign_in_stays_on_this_site_and_records_stay_out_of_caches() {
    let s = common::start().await;
    for next in ["/%09/evil.example", "//evil.example", "/%0A/evil.example", "https://evil.example"] {
        let page = reqwest::get(s.url(&format!("/signin?next={next}"))).await.unwrap().text().await.unwrap();
        assert!(page.contains("data-next=\"/\"") && !page.contains("evil.example"), "{next}: {page}");
    }
    for path in ["/api/v1/patients", "/api/v1/trials", "/api/v1/state", "/api/v1/grasps"] {
        let r = s.http.get(s.url(path)).send().await.unwrap();
        assert_eq!(r.headers().get("cache-control").map(|v| v.to_str().unwrap()), Some("no-store"), "{path}");
    }
    s.stop().await;
}

fn mode(path: &std::path::Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).permissions().mode() & 0o777
}

/// Under systemd, as the packaged service runs, with a umask that lets everybody read what it
/// writes and every debug log line on.
#[test]
fn under_systemd_what_the_service_writes_is_its_users_alone_and_no_secret_reaches_the_journal() {
    use std::io::{BufRead, Read};
    let data = tempfile::tempdir().unwrap();
    let dir = data.path().join("data");
    let mut child = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!(
            "umask 000; exec {} serve --bind 127.0.0.1:0 --data-dir {}",
            env!("CARGO_BIN_EXE_sixthfinger"),
            dir.display()
        ))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("INVOCATION_ID", "0123456789abcdef")
        .env("RUST_LOG", "debug")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The journal is standard output and standard error: the log's lines up to the one that
    // says the service runs.
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut journal = String::new();
    while !journal.contains("sixthfinger is running") {
        assert!(stdout.read_line(&mut journal).unwrap() > 0, "the service ended: {journal}");
    }
    let file = dir.join(sixthfinger::app::FIRST_RUN_FILE);
    let running = journal.lines().find(|l| l.contains("sixthfinger is running")).unwrap();
    assert!(running.contains(&file.display().to_string()), "the log names the file: {running}");
    // The rest is read as it comes, so that a full pipe never holds the service up.
    let rest = std::thread::spawn(move || {
        let mut rest = String::new();
        stdout.read_to_string(&mut rest).unwrap();
        rest
    });
    let mut stderr = child.stderr.take().unwrap();
    let errors = std::thread::spawn(move || {
        let mut text = String::new();
        stderr.read_to_string(&mut text).unwrap();
        text
    });
    let link = std::fs::read_to_string(&file).unwrap().trim().to_string();
    assert!(link.contains("/first-run?token="), "{link}");
    assert_eq!(mode(&file), 0o600, "the first-run file");
    assert_eq!(mode(&dir), 0o700, "the data folder");
    for db in ["sixthfinger.db", "sixthfinger.db-wal", "sixthfinger.db-shm"] {
        if dir.join(db).exists() {
            assert_eq!(mode(&dir.join(db)), 0o600, "{db}");
        }
    }
    assert_eq!(mode(&dir.join("recordings")), 0o700, "the recordings folder");
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let status = rt.block_on(async {
        let client = reqwest::Client::builder().redirect(reqwest::redirect::Policy::none()).build().unwrap();
        client.get(&link).send().await.unwrap().status().as_u16()
    });
    assert_eq!(status, 303, "the link signs the first admin in");
    assert!(!file.exists(), "a used link's file is removed");
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    child.wait().unwrap();
    journal += &rest.join().unwrap();
    journal += &errors.join().unwrap();
    let secret = link.split("token=").nth(1).unwrap();
    assert!(journal.contains("/first-run"), "the request is logged, by its path: {journal}");
    assert!(!journal.contains(secret), "the link's secret is in no log line");
}

#[test]
fn a_tls_key_that_others_may_read_is_refused_and_a_new_one_is_private() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let tls = dir.path().join("tls");
    let cwd = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let sixthfinger = |args: &[&str]| {
        let (ok, text, _) = common::run_to_exit(args, cwd);
        (ok, text)
    };
    let (ok, text) = sixthfinger(&["cert", "self-signed", "--host", "localhost", "--out", tls.to_str().unwrap()]);
    assert!(ok, "{text}");
    let key = tls.join("key.pem");
    assert_eq!(mode(&key), 0o600);
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    let config = dir.path().join("tls.toml");
    std::fs::write(&config, format!("[server]\ntls_cert = {:?}\ntls_key = {:?}\n", tls.join("cert.pem"), key)).unwrap();
    let data = dir.path().join("data");
    let (ok, text) = sixthfinger(&[
        "serve",
        "--config",
        config.to_str().unwrap(),
        "--bind",
        "127.0.0.1:0",
        "--data-dir",
        data.to_str().unwrap(),
    ]);
    assert!(!ok, "started with a key others may read: {text}");
    assert!(text.contains("mode 644") && text.contains(&format!("chmod 600 {}", key.display())), "{text}");
    // Writing the pair again over the wide key narrows it.
    let (ok, text) = sixthfinger(&["cert", "self-signed", "--host", "localhost", "--out", tls.to_str().unwrap()]);
    assert!(ok, "{text}");
    assert_eq!(mode(&key), 0o600, "an existing key file is narrowed too");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_changed_or_removed_audit_line_is_found_and_the_cli_cannot_say_who_it_is() {
    let s = common::start().await;
    let t = s.press("/api/v1/estop").await;
    assert_eq!(t.0, 200);
    for _ in 0..2 {
        sign_in_from(&s, "127.0.0.1", "nobody-here", "a long password").await;
    }
    audit(&s, 3).await;
    let data = s.stop().await;
    let dir = data.path().to_str().unwrap().to_string();
    let cwd = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    // A change on the command line is the real user's, whatever $USER says.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["user", "add", "carol", "--role", "observer", "--password-stdin", "--data-dir", &dir])
        .env("USER", "forged-name")
        .env_remove("SUDO_USER")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .and_then(|mut child| {
            use std::io::Write;
            child.stdin.take().unwrap().write_all(b"a long password\n")?;
            child.wait()
        })
        .unwrap();
    assert!(out.success());
    let (ok, text, _) = common::run_to_exit(&["audit", "verify", "--data-dir", &dir], cwd);
    assert!(ok && text.contains("intact"), "{text}");

    let db = data.path().join("sixthfinger.db");
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display())).await.unwrap();
    let (actor,): (String,) =
        sqlx::query_as("SELECT actor FROM audit WHERE action = 'user add'").fetch_one(&pool).await.unwrap();
    assert!(actor.starts_with("cli:") && !actor.contains("forged-name"), "{actor}");
    // Someone with the database file rewrites who pressed the e-stop.
    let (id, pressed_by): (i64, String) =
        sqlx::query_as("SELECT id, actor FROM audit WHERE action = 'POST /estop'").fetch_one(&pool).await.unwrap();
    sqlx::query("UPDATE audit SET actor = 'alice' WHERE id = ?").bind(id).execute(&pool).await.unwrap();
    let (ok, text, _) = common::run_to_exit(&["audit", "verify", "--data-dir", &dir], cwd);
    assert!(!ok && text.contains(&format!("broken at line #{id}")), "{text}");
    // Put back, then a line removed: the next one no longer follows.
    sqlx::query("UPDATE audit SET actor = ? WHERE id = ?").bind(pressed_by).bind(id).execute(&pool).await.unwrap();
    assert!(common::run_to_exit(&["audit", "verify", "--data-dir", &dir], cwd).0, "restored, it is intact again");
    sqlx::query("DELETE FROM audit WHERE id = ?").bind(id + 1).execute(&pool).await.unwrap();
    let (ok, text, _) = common::run_to_exit(&["audit", "verify", "--data-dir", &dir], cwd);
    assert!(!ok && text.contains(&format!("broken at line #{}", id + 2)), "{text}");
    pool.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn look_alike_names_are_refused() {
    let s = common::start().await;
    for name in ["paper cup\u{202e}", "pa\u{200b}per cup", "\u{2066}cup"] {
        let (code, answer) = s.post("/api/v1/objects", serde_json::json!({"name": name})).await;
        assert_eq!(code, 422, "{name:?}: {answer}");
        assert_eq!(answer["error"]["field"], "name", "{answer}");
        let (code, answer) = s.post("/api/v1/patients", serde_json::json!({"code": format!("P-1{name}")})).await;
        assert_eq!(code, 422, "{name:?}: {answer}");
    }
    let (code, answer) = s.post("/api/v1/objects", serde_json::json!({"name": "paper cup"})).await;
    assert_eq!(code, 201, "{answer}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_the_same_origin_checks_refuse_are_audited_within_a_rate() {
    let s = common::start().await;
    let evil = reqwest::Client::new();
    for _ in 0..30 {
        let r = evil
            .post(s.url("/api/v1/grasp/start"))
            .header("content-type", "application/json")
            .header("origin", "http://evil.example")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 403);
    }
    let r = evil.post(s.url("/api/v1/grasp/release")).header("host", "rebound.example").send().await.unwrap();
    assert_eq!(r.status().as_u16(), 421);
    let log = audit(&s, 10).await;
    let refused: Vec<&Value> =
        log.iter().filter(|e| e["detail"].as_str().unwrap_or("").starts_with("refused by the same-origin")).collect();
    assert_eq!(refused.len(), 10, "ten lines a minute from one address, not thirty-one: {log:?}");
    let first = refused.last().unwrap();
    assert_eq!((first["actor"].as_str(), first["status"].as_i64()), (Some("-"), Some(403)), "{first}");
    assert!(first["detail"].as_str().unwrap().contains("cross_origin"), "{first}");
    assert_eq!(first["action"], "POST /api/v1/grasp/start");
    assert_eq!(s.state().await["state"], "idle", "nothing started");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_left_open_ends_after_twelve_hours_however_active() {
    let s = common::start().await;
    add_user(&s, "alice").await;
    let (_, cookie, _, _) = s.sign_in("alice", "a long password").await;
    let cookie = cookie.unwrap();
    let get = |cookie: String| {
        let url = s.url("/api/v1/state");
        async move { reqwest::Client::new().get(url).header("cookie", cookie).send().await.unwrap().status().as_u16() }
    };
    assert_eq!(get(cookie.clone()).await, 200);
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", s.db().display())).await.unwrap();
    // Active a minute ago, signed in twelve hours and a minute ago.
    sqlx::query("UPDATE sessions SET created_at_ms = created_at_ms - 721 * 60 * 1000").execute(&pool).await.unwrap();
    assert_eq!(get(cookie).await, 401, "the session's lifetime is over");
    pool.close().await;
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signing_in_again_on_the_same_browser_ends_the_session_it_had() {
    let s = common::start().await;
    add_user(&s, "alice").await;
    add_user(&s, "bert").await;
    let (_, first, _, _) = s.sign_in("alice", "a long password").await;
    let first = first.unwrap();
    // The same browser signs in as bert: it sends alice's cookie with the sign-in.
    let r = reqwest::Client::new()
        .post(s.url("/api/v1/session"))
        .header("cookie", &first)
        .json(&serde_json::json!({"username": "bert", "password": "a long password"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let state = reqwest::Client::new().get(s.url("/api/v1/state")).header("cookie", &first).send().await.unwrap();
    assert_eq!(state.status().as_u16(), 401, "alice's session on that browser ended");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lease_that_ends_with_its_session_is_audited() {
    let s = common::start().await;
    add_user(&s, "alice").await;
    let (_, cookie, _, _) = s.sign_in("alice", "a long password").await;
    let alice = reqwest::Client::new();
    let r = alice
        .post(s.url("/api/v1/lease"))
        .header("cookie", cookie.unwrap())
        .header("content-type", "application/json")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", s.db().display())).await.unwrap();
    sqlx::query("UPDATE sessions SET last_seen_ms = last_seen_ms - 61 * 60 * 1000").execute(&pool).await.unwrap();
    pool.close().await;
    let (_, lease) = s.get("/api/v1/lease").await;
    assert!(lease["holder"].is_null(), "{lease}");
    let log = audit(&s, 1).await;
    let ended = log.iter().find(|e| e["action"] == "lease ended").unwrap_or_else(|| panic!("{log:?}"));
    assert_eq!(ended["actor"], "alice", "{ended}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_caller_cannot_take_every_viewer_slot() {
    use futures_util::StreamExt;
    use tokio_tungstenite::tungstenite::Message;
    let s = common::start_with(|c| (c.stream.max_viewers, c.stream.max_viewers_per_caller) = (6, 2)).await;
    let mut mine = Vec::new();
    for _ in 0..2 {
        mine.push(tokio_tungstenite::connect_async(s.stream_request("?fps=0")).await.unwrap().0);
    }
    let (mut third, _) = tokio_tungstenite::connect_async(s.stream_request("?fps=0")).await.unwrap();
    let close = loop {
        match third.next().await {
            Some(Ok(Message::Close(Some(frame)))) => break frame,
            Some(Ok(_)) => continue,
            other => panic!("the caller's third viewer is closed with a reason: {other:?}"),
        }
    };
    assert_eq!(u16::from(close.code), 1013);
    assert!(close.reason.contains("the most one account may"), "{}", close.reason);
    // Another account still gets a slot.
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let token = common::add_token(&s.db(), Role::Observer).await;
    let mut request = format!("ws://{}/api/v1/stream?fps=0", s.running.addr).into_client_request().unwrap();
    request.headers_mut().insert("authorization", format!("Bearer {token}").parse().unwrap());
    let (mut other, _) = tokio_tungstenite::connect_async(request).await.unwrap();
    let first = tokio::time::timeout(common::patience(3.0), other.next()).await.expect("an answer in time");
    assert!(matches!(first, Some(Ok(Message::Text(_)))), "another account's viewer gets telemetry: {first:?}");
    drop(mine);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_address_cannot_hold_every_connection() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = common::start_with(|c| {
        c.http.max_connections_per_address = 4;
        c.http.header_timeout_ms = 60_000;
    })
    .await;
    let addr = s.running.addr;
    // Six connections from one PC that send half a request and wait.
    let mut conns = Vec::new();
    for _ in 0..6 {
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        socket.bind("127.0.0.7:0".parse().unwrap()).unwrap();
        let mut c = socket.connect(addr).await.unwrap();
        c.write_all(format!("GET /api/v1/state HTTP/1.1\r\nHost: {addr}\r\n").as_bytes()).await.unwrap();
        conns.push(c);
    }
    let mut closed = 0;
    for c in conns.iter_mut() {
        let mut buf = [0u8; 256];
        // Liveness only: a refused connection is closed at once, a kept one stays open.
        if let Ok(Ok(0) | Err(_)) = tokio::time::timeout(common::patience(0.3), c.read(&mut buf)).await {
            closed += 1;
        }
    }
    assert_eq!(closed, 2, "the two beyond four from one address are closed, the others kept");
    let (code, _) = s.get("/api/v1/state").await;
    assert_eq!(code, 200, "another address is still served");
    drop(conns);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_token_has_an_owner_and_may_expire_and_a_removed_admins_tokens_are_orphaned() {
    let s = common::start().await;
    let root = common::client_with(&common::add_token(&s.db(), Role::Admin).await);
    let body = serde_json::json!({"username": "adam", "role": "admin", "password": "a long password"});
    assert_eq!(root.post(s.url("/api/v1/users")).json(&body).send().await.unwrap().status().as_u16(), 201);
    let (_, cookie, _, _) = s.sign_in("adam", "a long password").await;
    let adam = cookie.unwrap();
    let add = |name: &'static str, days: Option<u32>| {
        let (url, adam) = (s.url("/api/v1/tokens"), adam.clone());
        async move {
            let body = serde_json::json!({"name": name, "role": "observer", "expires_days": days});
            let r = reqwest::Client::new().post(url).header("cookie", adam).json(&body).send().await.unwrap();
            assert_eq!(r.status().as_u16(), 201);
            r.json::<Value>().await.unwrap()
        }
    };
    let ward = add("ward-script", None).await;
    assert_eq!(ward["owner"], "adam", "{ward}");
    let ward_secret = ward["token"].as_str().unwrap().to_string();
    let short = add("short-lived", Some(1)).await;
    let secret = short["token"].as_str().unwrap().to_string();
    let state = |secret: String| {
        let url = s.url("/api/v1/state");
        async move { common::client_with(&secret).get(url).send().await.unwrap().status().as_u16() }
    };
    assert_eq!(state(secret.clone()).await, 200, "works within its day");
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", s.db().display())).await.unwrap();
    sqlx::query("UPDATE api_tokens SET expires_at_ms = 1 WHERE name = 'short-lived'").execute(&pool).await.unwrap();
    pool.close().await;
    assert_eq!(state(secret).await, 401, "an expired token stops working");
    let r = root
        .post(s.url("/api/v1/tokens"))
        .json(&serde_json::json!({"name": "x", "role": "observer", "expires_days": 0}));
    assert_eq!(r.send().await.unwrap().status().as_u16(), 422, "0 days is no expiry");
    // adam's account is removed (another admin remains): his tokens still work, listed as
    // orphaned for review.
    let body = serde_json::json!({"username": "eve", "role": "admin", "password": "a long password"});
    assert_eq!(root.post(s.url("/api/v1/users")).json(&body).send().await.unwrap().status().as_u16(), 201);
    let removed = root.delete(s.url("/api/v1/users/adam")).header("content-type", "application/json").send().await;
    assert_eq!(removed.unwrap().status().as_u16(), 200);
    let tokens: Value = root.get(s.url("/api/v1/tokens")).send().await.unwrap().json().await.unwrap();
    let ward = tokens.as_array().unwrap().iter().find(|t| t["name"] == "ward-script").unwrap();
    assert_eq!((ward["owner"].as_str(), ward["orphaned"].as_bool()), (Some("adam"), Some(true)), "{ward}");
    assert_eq!(state(ward_secret).await, 200, "an orphaned token still works until an admin revokes it");
    let harness = tokens.as_array().unwrap().iter().find(|t| t["owner"] == "cli:harness").unwrap();
    assert_eq!(harness["orphaned"], false, "a command line's token has no account to lose");
    let page = root.get(s.url("/admin")).send().await.unwrap().text().await.unwrap();
    assert!(page.contains("orphaned"), "the Accounts page marks it");
    s.stop().await;
}

/// Under TLS the session cookie is `__Host-` (the browser keeps it for this host alone, Secure)
/// and every answer tells the browser to come back over HTTPS only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn under_tls_the_cookie_is_host_only_and_browsers_are_told_to_keep_to_https() {
    use rustls::pki_types::{pem::PemObject, CertificateDer, ServerName};
    use std::io::{Read, Write};
    let dir = tempfile::tempdir().unwrap();
    let tls = dir.path().join("tls");
    let cwd = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let (ok, text, _) =
        common::run_to_exit(&["cert", "self-signed", "--host", "localhost", "--out", tls.to_str().unwrap()], cwd);
    assert!(ok, "{text}");
    let mut config = sixthfinger::config::Config::default();
    config.server.bind = "127.0.0.1:0".parse().unwrap();
    config.server.data_dir = dir.path().join("data");
    config.server.hosts = vec!["localhost".into()];
    (config.server.tls_cert, config.server.tls_key) = (Some(tls.join("cert.pem")), Some(tls.join("key.pem")));
    let db = config.database_path();
    let running = sixthfinger::app::start(config).await.expect("serves TLS");
    let store = sixthfinger::store::Store::attach(&db).await.unwrap();
    sixthfinger::auth::Accounts::of(&store).add_user("alice", Role::Therapist, Some("a long password")).await.unwrap();
    store.close().await;

    let port = running.addr.port();
    let answer = tokio::task::spawn_blocking(move || {
        let mut roots = rustls::RootCertStore::empty();
        for cert in CertificateDer::pem_file_iter(tls.join("cert.pem")).unwrap() {
            roots.add(cert.unwrap()).unwrap();
        }
        // ring, as the service uses (see docs/architecture.md).
        #[allow(deprecated)]
        let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
        let client = rustls::ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots)
            .with_no_client_auth();
        let name = ServerName::try_from("localhost").unwrap();
        let connection = rustls::ClientConnection::new(std::sync::Arc::new(client), name).unwrap();
        let tcp = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
        let mut stream = rustls::StreamOwned::new(connection, tcp);
        let body = r#"{"username": "alice", "password": "a long password"}"#;
        write!(
            stream,
            "POST /api/v1/session HTTP/1.1\r\nHost: localhost:{port}\r\nContent-Type: application/json\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .unwrap();
        let mut answer = String::new();
        // The server may close without a TLS close_notify once it has answered.
        let _ = stream.read_to_string(&mut answer);
        answer
    })
    .await
    .unwrap();
    let head = answer.to_ascii_lowercase();
    assert!(head.starts_with("http/1.1 200"), "{answer}");
    assert!(head.contains("strict-transport-security: max-age=31536000"), "{answer}");
    let cookie = head.lines().find(|l| l.starts_with("set-cookie:")).expect("a cookie");
    assert!(cookie.contains("__host-sixthfinger_session=") && cookie.contains("; secure"), "{cookie}");
    assert!(cookie.contains("path=/") && !cookie.contains("domain="), "{cookie}");
    running.stop().await.unwrap();
}
