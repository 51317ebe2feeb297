//! Host death and hangs, with every part in a process of its own as in the clinic: the service
//! (`sixthfinger serve`) drives `sixthfinger sim servo` over its pty; the test kills or stops the
//! service mid-grasp and reads the servo's registers over the same pty, as ROBOTIS's tools would.
//! (A binary of its own: its processes open and lock ptys, which must not race the driver tests'.)

use sixthfinger::servo::bus::{Bus, SerialPort};
use sixthfinger::servo::mx64::TendonRange;
use std::time::{Duration, Instant};

/// The service as its own process, on the standalone virtual servo at `port`: its child, and
/// its HTTP address once it is ready.
fn serve(dir: &std::path::Path, port: &str) -> (std::process::Child, String) {
    serve_attempt(dir, port, 1)
}

fn serve_attempt(dir: &std::path::Path, port: &str, attempt: u32) -> (std::process::Child, String) {
    let config = format!(
        "[server]\nbind = \"127.0.0.1:0\"\n[hardware]\nservo = \"mx64\"\n[servo]\nport = \"{port}\"\nbaud = 1000000\n[trigger]\ndevice = \"\"\n"
    );
    match spawn_service(dir, "servo.toml", &config) {
        (child, Some(addr)) => (child, addr),
        (mut child, None) => {
            // A very busy host can make the other process's virtual servo miss even a pty's
            // PING deadline: try again, as a supervisor would.
            assert!(attempt < 3, "the service did not start on the virtual servo (see its log above)");
            let _ = child.wait();
            serve_attempt(dir, port, attempt + 1)
        }
    }
}

/// `sixthfinger serve` with `config` written to `dir/name`: its child, and its HTTP address once
/// it printed one (`None` when it ended first).
fn spawn_service(dir: &std::path::Path, name: &str, config: &str) -> (std::process::Child, Option<String>) {
    use std::io::BufRead;
    let path = dir.join(name);
    std::fs::write(&path, config).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["serve", "--config", path.to_str().unwrap(), "--data-dir", dir.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = lines.by_ref().map_while(Result::ok).find_map(|line| {
        let at = line.find("http://")?;
        Some(line[at + "http://".len()..].split('/').next().unwrap().to_string())
    });
    // Keep reading its output, so that it never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    (child, addr)
}

fn token(dir: &std::path::Path) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["token", "add", &sixthfinger::auth::new_secret("t")[..12], "--role", "therapist"])
        .args(["--data-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().last().unwrap().trim().to_string()
}

fn start_grasp(addr: &str, token: &str) {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let r = reqwest::Client::new()
            .post(format!("http://{addr}/api/v1/grasp/start"))
            .header("content-type", "application/json")
            .header("authorization", format!("Bearer {token}"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 200, "{}", r.text().await.unwrap());
    });
}

/// Waits until the service's control thread has ticked a few times (so it wrote its goals).
fn until_idle_goals_are_written(addr: &str, token: &str) {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let deadline = Instant::now() + Duration::from_secs(15);
        loop {
            let t: serde_json::Value = reqwest::Client::new()
                .get(format!("http://{addr}/api/v1/state"))
                .header("authorization", format!("Bearer {token}"))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if t["state"] == "idle" && t["frame_seq"].as_u64() > Some(3) {
                return;
            }
            assert!(Instant::now() < deadline, "the restarted service never ticked: {t}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    });
}

fn register(port: &str, r: &sixthfinger::servo::mx64::Register) -> i64 {
    let mut bus = Bus::new(SerialPort::open(port, 1_000_000).unwrap(), Duration::ZERO);
    r.decode(&bus.read(1, r.addr, r.size as u16).unwrap().params)
}

/// Host death (SIGKILL) and a hang (SIGSTOP) mid-grasp, against `sixthfinger sim servo` in a
/// process of its own, read over its pty as ROBOTIS's tools would: the watchdog has fired 105 ms
/// later, and the next start of the service turns the torque off before anything else.
#[test]
fn a_killed_or_hung_service_lets_the_watchdog_stop_the_servo_and_a_restart_turns_torque_off() {
    use sixthfinger::servo::mx64;
    use std::io::BufRead;
    let mut servo = std::process::Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["sim", "servo"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(servo.stdout.take().unwrap());
    let mut port = String::new();
    out.read_line(&mut port).unwrap();
    let port = port.trim().to_string();
    let dir = tempfile::tempdir().unwrap();

    for hang in [false, true] {
        let (mut service, addr) = serve(dir.path(), &port);
        start_grasp(&addr, &token(dir.path()));
        std::thread::sleep(Duration::from_millis(300));
        if hang {
            let stopped =
                std::process::Command::new("kill").args(["-STOP", &service.id().to_string()]).status().unwrap();
            assert!(stopped.success());
        } else {
            service.kill().unwrap();
        }
        let quiet = Instant::now();
        std::thread::sleep(Duration::from_millis(105));
        if hang {
            // A supervisor ends a hung service (systemd's WatchdogSec); the servo did not wait for it.
            service.kill().unwrap();
        }
        service.wait().unwrap();
        let (watchdog, torque) = (register(&port, &mx64::BUS_WATCHDOG), register(&port, &mx64::TORQUE_ENABLE));
        assert_eq!(watchdog, 0xFF, "hang={hang}: the watchdog fired within {:?} of the last packet", quiet.elapsed());
        assert_eq!(torque, 1, "the watchdog stops the servo; it does not release it");

        // The supervisor's restart: set-up turns the torque off first and clears the watchdog;
        // the idle finger is then held open at the approach current.
        let (mut restarted, addr) = serve(dir.path(), &port);
        until_idle_goals_are_written(&addr, &token(dir.path()));
        restarted.kill().unwrap();
        restarted.wait().unwrap();
        let open = TendonRange::default().open;
        assert_eq!(register(&port, &mx64::GOAL_POSITION), open, "hang={hang}: after the restart the finger is let go");
        let approach =
            mx64::current_to_raw(sixthfinger::domain::settings::GraspSettings::default().approach_current_ma);
        assert_eq!(register(&port, &mx64::GOAL_CURRENT), approach, "hang={hang}: at the approach current");
    }
    servo.kill().unwrap();
    servo.wait().unwrap();
}

/// A child process that is killed when dropped, also when a test fails midway (it would
/// otherwise outlive the test and hold its output open).
struct Killed(std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The service as its own process on the embedded simulator, with `dir` as its data folder.
fn serve_simulated(dir: &std::path::Path) -> (Killed, String) {
    let (child, addr) = spawn_service(dir, "sim.toml", "[server]\nbind = \"127.0.0.1:0\"\n");
    let child = Killed(child);
    (child, addr.expect("the service printed its address"))
}

/// A client of one service process, with a therapist's token.
struct Api {
    http: reqwest::Client,
    base: String,
    token: String,
}

impl Api {
    async fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<serde_json::Value>,
    ) -> (u16, serde_json::Value) {
        let mut r = self
            .http
            .request(method, format!("{}{path}", self.base))
            .header("authorization", format!("Bearer {}", self.token))
            .header("content-type", "application/json");
        if let Some(b) = body {
            r = r.body(b.to_string());
        }
        let r = r.send().await.unwrap();
        (r.status().as_u16(), r.json().await.unwrap_or(serde_json::Value::Null))
    }

    async fn post(&self, path: &str, body: serde_json::Value) -> (u16, serde_json::Value) {
        self.call(reqwest::Method::POST, path, Some(body)).await
    }

    async fn get(&self, path: &str) -> serde_json::Value {
        let (code, body) = self.call(reqwest::Method::GET, path, None).await;
        assert_eq!(code, 200, "GET {path}: {body}");
        body
    }

    /// Waits until grasp `id`'s end is in the database (the recorder writes it just after the
    /// finger is idle), as the dashboard waits for `grasp_saved` before it offers the trial.
    async fn until_saved(&self, id: i64) {
        let deadline = Instant::now() + Duration::from_secs(10);
        while self.get(&format!("/api/v1/grasps/{id}")).await["end_reason"].is_null() {
            assert!(Instant::now() < deadline, "grasp #{id} was never saved");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn until(&self, what: &str, pred: impl Fn(&serde_json::Value) -> bool) -> serde_json::Value {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let t = self.get("/api/v1/state").await;
            if pred(&t) {
                return t;
            }
            assert!(Instant::now() < deadline, "never {what}: {t}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// SIGKILL mid-grasp, while its recording is being written and a trial is on its way to the
/// database: after the restart every trial that was answered is there as it was answered, the
/// grasp cut short is `aborted` with no statistics, and its recording is kept and readable up
/// to about a second before the kill.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_service_killed_mid_grasp_and_mid_write_keeps_every_trial_and_the_recording() {
    use serde_json::json;
    let dir = tempfile::tempdir().unwrap();
    let (service, addr) = serve_simulated(dir.path());
    let api = Api { http: reqwest::Client::new(), base: format!("http://{addr}"), token: token(dir.path()) };
    let (code, cup) = api.post("/api/v1/objects", json!({"name": "cup"})).await;
    assert_eq!(code, 201, "{cup}");
    let mut answered = Vec::new();
    let cup = cup["id"].clone();
    let grasp = |n: u64| {
        let (api, cup) = (&api, cup.clone());
        async move {
            let (code, body) = api.post("/api/v1/grasp/start", json!({"object_id": cup})).await;
            assert_eq!(code, 200, "grasp {n}: {body}");
            api.until("holding", |t| t["state"] == "holding").await;
            body["grasp_id"].as_i64().unwrap()
        }
    };
    for n in 0..4 {
        let id = grasp(n).await;
        assert_eq!(api.post("/api/v1/grasp/release", json!({})).await.0, 200);
        api.until("idle", |t| t["state"] == "idle").await;
        api.until_saved(id).await;
        if n < 3 {
            let outcome = if n % 2 == 0 { "success" } else { "failure" };
            let (code, trial) = api
                .post("/api/v1/trials", json!({"grasp_id": id, "outcome": outcome, "notes": format!("trial {n}")}))
                .await;
            assert_eq!(code, 201, "{trial}");
            answered.push(trial);
        }
    }
    let last_finished = answered.last().unwrap()["grasp_id"].as_i64().unwrap() + 1;
    let cut_short = grasp(4).await;
    // Over a second of the grasp's frames handed to the recorder.
    let seq = api.get("/api/v1/state").await["frame_seq"].as_u64().unwrap();
    api.until("40 frames into the grasp", |t| t["frame_seq"].as_u64().unwrap() > seq + 40).await;
    // A trial on its way as the service dies: it is saved whole or not at all.
    let in_flight = {
        let (http, url, token) = (api.http.clone(), format!("{}/api/v1/trials", api.base), api.token.clone());
        tokio::spawn(async move {
            http.post(url)
                .header("authorization", format!("Bearer {token}"))
                .header("content-type", "application/json")
                .body(json!({"grasp_id": last_finished, "outcome": "success", "notes": "in flight"}).to_string())
                .send()
                .await
                .map(|r| r.status().as_u16())
        })
    };
    tokio::time::sleep(Duration::from_millis(2)).await;
    drop(service);
    let in_flight = in_flight.await.unwrap().ok();

    let (_service, addr) = serve_simulated(dir.path());
    let api = Api { base: format!("http://{addr}"), ..api };
    let trials = api.get("/api/v1/trials").await;
    let trials = trials.as_array().unwrap();
    for before in &answered {
        let after = trials.iter().find(|t| t["id"] == before["id"]).unwrap_or_else(|| panic!("lost {before}"));
        assert_eq!(after, before, "a trial answered before the kill is as it was answered");
    }
    match trials.iter().find(|t| t["grasp_id"] == last_finished) {
        Some(t) => assert_eq!((&t["outcome"], &t["notes"]), (&json!("success"), &json!("in flight")), "{t}"),
        None => assert_ne!(in_flight, Some(201), "a trial answered 201 is never lost"),
    }
    let g = api.get(&format!("/api/v1/grasps/{cut_short}")).await;
    assert_eq!(g["end_reason"], "aborted", "{g}");
    assert!(g["peak_current_ma"].is_null() && g["slip_count"].is_null(), "an aborted grasp has no statistics: {g}");
    let rec = api.get(&format!("/api/v1/grasps/{cut_short}/recording")).await;
    assert_eq!(rec["complete"], false, "{rec}");
    let recording = sixthfinger::sensor::recording::Recording::open(
        &dir.path().join("recordings").join(rec["id"].as_str().unwrap()),
    )
    .expect("the recording cut short opens");
    assert!(
        recording.index.len() >= 25,
        "it holds the grasp up to a second before the kill: {} frames",
        recording.index.len()
    );
    recording.decode_rgb(recording.index.len() - 1).expect("its last frame decodes");
    eprintln!(
        "after SIGKILL: {} trials intact, grasp #{cut_short} aborted, its partial recording holds {} frames (in-flight trial: {in_flight:?})",
        answered.len(),
        recording.index.len()
    );
    // The aborted grasp is never the default target of a trial.
    let (code, body) = api.post("/api/v1/trials", json!({"outcome": "failure"})).await;
    assert!(code != 201 || body["grasp_id"] != cut_short, "{code} {body}");
}
