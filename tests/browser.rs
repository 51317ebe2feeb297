//! The dashboard in real headless browsers, Chromium (Debian's `chromedriver`) and Firefox
//! (`geckodriver` from crates.io), driven over W3C WebDriver: it loads, frames stream in, Start
//! moves the finger through its states, Release ends the grasp and the therapist logs the trial
//! from the form.
//!
//! Outside CI a browser whose driver is not installed is skipped with a message; in CI (`CI`
//! set) a missing driver fails the test.

mod common;

use base64::Engine;
use serde_json::{json, Value};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

/// A minimal W3C WebDriver client: just the calls this test needs.
struct Browser {
    http: reqwest::Client,
    session: String,
    driver: Child,
    _profile: tempfile::TempDir,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Chromium,
    Firefox,
}

/// The first of `names` found as given or on the PATH (cargo installs into ~/.cargo/bin).
fn find(names: &[&str]) -> Option<std::path::PathBuf> {
    let mut dirs: Vec<std::path::PathBuf> =
        std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default()).collect();
    if let Some(home) = std::env::var_os("HOME") {
        dirs.push(std::path::Path::new(&home).join(".cargo/bin"));
    }
    names.iter().find_map(|n| {
        let p = std::path::Path::new(n);
        if p.is_absolute() {
            return p.exists().then(|| p.to_path_buf());
        }
        dirs.iter().map(|d| d.join(n)).find(|c| c.exists())
    })
}

impl Browser {
    async fn launch(kind: Kind) -> Option<Browser> {
        let (driver_names, browser_names, install): (&[&str], &[&str], &str) = match kind {
            Kind::Chromium => (
                &["chromedriver", "/usr/lib/chromium/chromedriver"],
                &["chromium"],
                "apt-get install chromium chromium-driver",
            ),
            Kind::Firefox => (
                &["geckodriver"],
                &["firefox-esr", "firefox"],
                "apt-get install firefox-esr; cargo install geckodriver",
            ),
        };
        let (Some(driver_path), Some(browser_path)) = (find(driver_names), find(browser_names)) else {
            assert!(
                std::env::var_os("CI").is_none(),
                "{kind:?} or its WebDriver is missing in CI: .ci/run must install them ({install})"
            );
            eprintln!("SKIPPED: {kind:?} or its WebDriver is not installed ({install})");
            return None;
        };
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let driver = Command::new(driver_path)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("the WebDriver starts");
        let http = reqwest::Client::new();
        let base = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(10);
        while http.get(format!("{base}/status")).send().await.is_err() {
            assert!(Instant::now() < deadline, "the WebDriver did not come up");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let profile = tempfile::tempdir().unwrap();
        let caps = match kind {
            Kind::Chromium => json!({"browserName": "chrome", "goog:chromeOptions": {
                "binary": browser_path,
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                         "--disable-quic", "--no-first-run", "--disable-background-networking",
                         "--disable-component-update", "--disable-sync", "--window-size=1400,1000",
                         format!("--user-data-dir={}", profile.path().display())]
            }}),
            Kind::Firefox => json!({"browserName": "firefox", "moz:firefoxOptions": {
                "binary": browser_path,
                "args": ["-headless", "--width=1400", "--height=1000"],
                "prefs": {"app.update.auto": false, "datareporting.policy.dataSubmissionEnabled": false,
                          "network.captive-portal-service.enabled": false, "browser.shell.checkDefaultBrowser": false}
            }}),
        };
        let r: Value = http
            .post(format!("{base}/session"))
            .json(&json!({"capabilities": {"alwaysMatch": caps}}))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let session =
            r["value"]["sessionId"].as_str().unwrap_or_else(|| panic!("no {kind:?} session: {r}")).to_string();
        Some(Browser { http, session: format!("{base}/session/{session}"), driver, _profile: profile })
    }

    async fn call(&self, method: reqwest::Method, path: &str, body: Value) -> Value {
        let mut req = self.http.request(method, format!("{}{path}", self.session));
        if !body.is_null() {
            req = req.json(&body);
        }
        let r: Value = req.send().await.unwrap().json().await.unwrap();
        if r["value"].get("error").is_some() {
            panic!("webdriver {path}: {r}");
        }
        r["value"].clone()
    }

    async fn goto(&self, url: &str) {
        self.call(reqwest::Method::POST, "/url", json!({"url": url})).await;
    }

    async fn js(&self, script: &str) -> Value {
        self.call(reqwest::Method::POST, "/execute/sync", json!({"script": script, "args": []})).await
    }

    async fn click(&self, css: &str) {
        let e = self.call(reqwest::Method::POST, "/element", json!({"using": "css selector", "value": css})).await;
        let id = e[ELEMENT].as_str().unwrap().to_string();
        // As a person would: bring it to the middle of the window (clear of the sticky footer).
        let script = "arguments[0].scrollIntoView({block: 'center'})";
        self.call(reqwest::Method::POST, "/execute/sync", json!({"script": script, "args": [e]})).await;
        self.call(reqwest::Method::POST, &format!("/element/{id}/click"), json!({})).await;
    }

    /// Evaluates `script` until it returns true.
    async fn until(&self, secs: f64, what: &str, script: &str) {
        let deadline = Instant::now() + Duration::from_secs_f64(secs);
        loop {
            if self.js(script).await == Value::Bool(true) {
                return;
            }
            if Instant::now() > deadline {
                let state = self.js("return document.querySelector('#state')?.textContent").await;
                let fault = self.js("return document.querySelector('#fault')?.textContent").await;
                panic!("timed out waiting for {what} (state shown: {state}, fault: {fault})");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn screenshot(&self, path: &std::path::Path) {
        let b64 = self.call(reqwest::Method::GET, "/screenshot", Value::Null).await;
        let png = base64::engine::general_purpose::STANDARD.decode(b64.as_str().unwrap()).unwrap();
        std::fs::write(path, png).unwrap();
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // Close the browser through its driver, then stop the driver.
        let url = self.session.clone();
        let _ = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
            rt.block_on(async { reqwest::Client::new().delete(url).send().await.ok() });
        })
        .join();
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

fn state_is(s: &str) -> String {
    format!("return document.querySelector('#state').textContent.trim() === '{s}'")
}

/// One browser at a time: two at once on a small CI machine would measure each other.
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_streams_and_runs_a_grasp_in_chromium() {
    dashboard_streams_and_runs_a_grasp(Kind::Chromium).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_streams_and_runs_a_grasp_in_firefox() {
    dashboard_streams_and_runs_a_grasp(Kind::Firefox).await;
}

async fn dashboard_streams_and_runs_a_grasp(kind: Kind) {
    let _one = ONE_AT_A_TIME.lock().await;
    let s = common::start().await;
    let (code, _) = s.post("/api/v1/objects", json!({"name": "water bottle", "mass_g": 200})).await;
    assert_eq!(code, 201);
    let Some(b) = Browser::launch(kind).await else { return };
    b.goto(&s.url("/")).await;
    b.until(10.0, "idle shown", &state_is("idle")).await;
    b.until(10.0, "first frames", "return window.sixthfinger.framesReceived > 5").await;
    // Which detectors rate the frames, under their bars: the baselines with the simulator.
    b.until(
        3.0,
        "detector names shown",
        "return document.querySelector('#touch-detector').textContent === 'diff-baseline' \
         && document.querySelector('#slip-detector').textContent === 'marker-flow-baseline'",
    )
    .await;

    // Frame rate reaching the browser, over three seconds.
    let f0 = b.js("return window.sixthfinger.framesReceived").await.as_f64().unwrap();
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let f1 = b.js("return window.sixthfinger.framesReceived").await.as_f64().unwrap();
    let fps = (f1 - f0) / t0.elapsed().as_secs_f64();
    eprintln!("frames per second reaching {kind:?}: {fps:.1}");
    // The stream runs at 25 fps; the bound leaves room for a busy 2-core CI machine, and still
    // tells a live image from one that updates now and then.
    assert!(fps > 10.0, "the dashboard gets a live image: {fps:.1} fps");
    // A new frame may be loading at any instant: wait for one that is complete.
    b.until(2.0, "a decoded 320×240 tactile image", "const i = document.querySelector('#tactile'); return i.complete && i.naturalWidth === 320 && i.naturalHeight === 240").await;

    b.js("const o = document.querySelector('#object'); o.value = [...o.options].find(x => x.textContent.includes('water bottle')).value; o.dispatchEvent(new Event('change'));").await;
    b.click("#start").await;
    b.until(5.0, "holding shown", &state_is("holding")).await;
    // The grip-current chart (uPlot) draws the present current: its colour is on the chart's canvas.
    b.until(
        3.0,
        "present current drawn on the chart",
        "const c = document.querySelector('#current-chart canvas'); if (!c || !c.width || !c.height) return false; \
         const hex = getComputedStyle(document.documentElement).getPropertyValue('--chart-present').trim(); \
         const want = [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16)); \
         const px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         let n = 0; \
         for (let i = 0; i < px.length; i += 4) \
           if (px[i + 3] > 200 && want.every((v, k) => Math.abs(px[i + k] - v) < 16)) n++; \
         return n > 50",
    )
    .await;
    // The touch's grip change was written: the footer has both latencies.
    b.until(
        3.0,
        "latency shown",
        r"return /^decision \d+\.\d \/ \d+\.\d ms · servo \d+\.\d \/ \d+\.\d ms$/.test(document.querySelector('#latency').textContent)",
    )
    .await;
    let shot = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("dashboard-holding-{kind:?}.png"));
    b.screenshot(&shot).await;
    eprintln!("screenshot: {}", shot.display());
    let t = s.state().await;
    assert_eq!(t["state"], "holding");
    assert!(t["object_id"].is_i64(), "the grasp was started for the selected object: {t}");

    // The sensor cable is pulled and plugged back: the page says so, then clears the alarm.
    let (code, _) = s.put("/api/v1/sim/faults", json!({"sensor_disconnected": true})).await;
    assert_eq!(code, 200);
    b.until(
        3.0,
        "sensor alarm shown",
        "const a = document.querySelector('#sensor-alarm'); return !a.hidden && a.textContent.includes('grip held')",
    )
    .await;
    let (code, _) = s.put("/api/v1/sim/faults", json!({})).await;
    assert_eq!(code, 200);
    b.until(3.0, "sensor alarm cleared", "return document.querySelector('#sensor-alarm').hidden").await;
    b.until(3.0, "still holding", &state_is("holding")).await;

    b.click("#release").await;
    b.until(5.0, "idle after release", &state_is("idle")).await;
    b.until(5.0, "trial form offered", "return document.querySelector('#trial-title').textContent.includes('#')").await;
    b.click("#trial-form input[value=success]").await;
    b.click("#trial-form button[type=submit]").await;
    b.until(5.0, "trial listed", "return document.querySelector('#trials').textContent.includes('water bottle')").await;
    let (_, stats) = s.get("/api/v1/stats/objects").await;
    assert_eq!(stats[0]["successes"], 1, "{stats}");
}
