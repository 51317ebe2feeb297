//! The dashboard in real headless browsers, Chromium (Debian's `chromedriver`) and Firefox
//! (`geckodriver` from crates.io), driven over W3C WebDriver: a therapist signs in on the
//! sign-in page, frames stream in, Start moves the finger through its states, Release ends the
//! grasp and the trial is logged from the form; the first-run link makes the first admin, who
//! chooses a password and manages accounts and tokens; an observer watches without controls; a
//! second therapist takes control over and the first page says so.
//!
//! Outside CI a browser whose driver is not installed is skipped with a message; in CI (`CI`
//! set) a missing driver fails the test.

mod common;

use base64::Engine;
use common::{Role, TestServer};
use serde_json::{json, Value};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

/// A minimal W3C WebDriver client: just the calls this test needs.
struct Browser {
    kind: Kind,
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
        Some(Browser { kind, http, session: format!("{base}/session/{session}"), driver, _profile: profile })
    }

    /// A WebDriver command: its value, or the driver's error.
    async fn try_call(&self, method: reqwest::Method, path: &str, body: Value) -> Result<Value, Value> {
        let mut req = self.http.request(method, format!("{}{path}", self.session));
        if !body.is_null() {
            req = req.json(&body);
        }
        let r: Value = req.send().await.unwrap().json().await.unwrap();
        match r["value"].get("error") {
            Some(_) => Err(r),
            None => Ok(r["value"].clone()),
        }
    }

    async fn call(&self, method: reqwest::Method, path: &str, body: Value) -> Value {
        self.try_call(method, path, body).await.unwrap_or_else(|r| panic!("webdriver {path}: {r}"))
    }

    async fn goto(&self, url: &str) {
        self.call(reqwest::Method::POST, "/url", json!({"url": url})).await;
    }

    async fn js(&self, script: &str) -> Value {
        self.call(reqwest::Method::POST, "/execute/sync", json!({"script": script, "args": []})).await
    }

    /// The element `css` picks (its WebDriver reference) and its id.
    async fn element(&self, css: &str) -> (Value, String) {
        let e = self.call(reqwest::Method::POST, "/element", json!({"using": "css selector", "value": css})).await;
        let id = e[ELEMENT].as_str().unwrap().to_string();
        (e, id)
    }

    async fn click(&self, css: &str) {
        let (e, id) = self.element(css).await;
        // As a person would: bring it to the middle of the window (clear of the sticky footer).
        let script = "arguments[0].scrollIntoView({block: 'center'})";
        self.call(reqwest::Method::POST, "/execute/sync", json!({"script": script, "args": [e]})).await;
        self.call(reqwest::Method::POST, &format!("/element/{id}/click"), json!({})).await;
    }

    /// Presses the mouse's button on the element `css`, holds it `hold_ms`, and lets go: real
    /// pointer events, as a finger on a touch screen or a mouse makes them.
    async fn press_and_hold(&self, css: &str, hold_ms: u64) {
        let (e, _) = self.element(css).await;
        let script = "arguments[0].scrollIntoView({block: 'center'})";
        self.call(reqwest::Method::POST, "/execute/sync", json!({"script": script, "args": [e.clone()]})).await;
        let actions = json!({"actions": [{
            "type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"},
            "actions": [
                {"type": "pointerMove", "origin": e, "x": 0, "y": 0},
                {"type": "pointerDown", "button": 0},
                {"type": "pause", "duration": hold_ms},
                {"type": "pointerUp", "button": 0},
            ],
        }]});
        self.call(reqwest::Method::POST, "/actions", actions).await;
    }

    /// Types `text` into the field `css`, as keystrokes, in place of what it held.
    async fn type_into(&self, css: &str, text: &str) {
        let (_, id) = self.element(css).await;
        self.call(reqwest::Method::POST, &format!("/element/{id}/clear"), json!({})).await;
        self.call(reqwest::Method::POST, &format!("/element/{id}/value"), json!({"text": text})).await;
    }

    /// Whether the element `css` is rendered (not hidden, not inside something hidden).
    async fn shown(&self, css: &str) -> bool {
        let script = format!("return document.querySelector('{css}')?.checkVisibility() ?? false");
        self.js(&script).await == Value::Bool(true)
    }

    /// Evaluates `script` until it returns true.
    async fn until(&self, secs: f64, what: &str, script: &str) {
        let deadline = Instant::now() + common::patience(secs);
        loop {
            // A script may meet a page being replaced (after a click that navigates): try again.
            let body = json!({"script": script, "args": []});
            if self.try_call(reqwest::Method::POST, "/execute/sync", body).await == Ok(Value::Bool(true)) {
                return;
            }
            if Instant::now() > deadline {
                let page = self
                    .js("return [location.href, ...['#state', '#fault', '#notices', '.form-error:not([hidden])'] \
                         .map((c) => document.querySelector(c)?.textContent.trim())]")
                    .await;
                panic!("timed out waiting for {what} (page, state, fault, notices, form error: {page})");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Saves the window as `NAME-BROWSER.png` in the tests' temporary folder.
    async fn screenshot(&self, name: &str) {
        let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{:?}.png", self.kind));
        let b64 = self.call(reqwest::Method::GET, "/screenshot", Value::Null).await;
        let png = base64::engine::general_purpose::STANDARD.decode(b64.as_str().unwrap()).unwrap();
        std::fs::write(&path, png).unwrap();
        eprintln!("screenshot: {}", path.display());
    }

    /// Waits until a page has loaded at `path` (its modules have run once it is complete).
    async fn at(&self, path: &str) {
        let script = format!("return location.pathname === '{path}' && document.readyState === 'complete'");
        self.until(10.0, &format!("the page {path}"), &script).await;
    }

    /// Signs in on the sign-in page as a person would, from the dashboard's address, and waits
    /// for the dashboard.
    async fn sign_in(&self, s: &TestServer, user: &str, password: &str) {
        self.goto(&s.url("/")).await;
        self.at("/signin").await;
        self.type_into("#username", user).await;
        self.type_into("#password", password).await;
        self.click("#signin").await;
        self.at("/").await;
        self.until(5.0, "signed in", &format!("return document.querySelector('#who')?.dataset.user === '{user}'"))
            .await;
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

/// The password the tests give the account `name`.
fn password_of(name: &str) -> String {
    format!("{name}-secret-1")
}

/// Adds the account `name` with `role` and its password, as an admin does (`admin` is a client
/// with an admin's token).
async fn add_account(s: &TestServer, admin: &reqwest::Client, name: &str, role: &str) {
    let body = json!({"username": name, "role": role, "password": password_of(name)});
    let r = admin.post(s.url("/api/v1/users")).json(&body).send().await.unwrap();
    assert_eq!(r.status(), 201, "account {name} added: {}", r.text().await.unwrap());
}

/// A client signed in as `name` with a session cookie, as another browser would be; requests
/// that change something must still say `Content-Type: application/json` (`.json(…)`).
async fn signed_in_client(s: &TestServer, name: &str) -> reqwest::Client {
    s.signed_in_client(name, &password_of(name)).await
}

/// The harness's token took the control lease with its first control action: it gives it back,
/// so that the browser's first action takes it.
async fn give_back_lease(s: &TestServer) {
    let (code, body) = s.send(reqwest::Method::DELETE, "/api/v1/lease", None).await;
    assert_eq!(code, 200, "{body}");
}

/// Waits for a live dashboard: idle shown and frames arriving.
async fn dashboard_is_live(b: &Browser) {
    b.until(10.0, "idle shown", &state_is("idle")).await;
    b.until(10.0, "first frames", "return window.sixthfinger.framesReceived > 5").await;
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
    give_back_lease(&s).await;
    add_account(&s, &s.client(Role::Admin).await, "tess", "therapist").await;
    let Some(b) = Browser::launch(kind).await else { return };

    // A wrong password: the page says so and clears the field for another try.
    b.goto(&s.url("/")).await;
    b.at("/signin").await;
    b.type_into("#username", "tess").await;
    b.type_into("#password", "not-her-password").await;
    b.click("#signin").await;
    b.until(
        5.0,
        "the sign-in error shown",
        "const e = document.querySelector('#signin-error'); \
         return !e.hidden && e.textContent.includes('Wrong user name or password') \
         && document.querySelector('#password').value === '' && document.activeElement.id === 'password'",
    )
    .await;
    b.screenshot("signin").await;
    b.sign_in(&s, "tess", &password_of("tess")).await;
    dashboard_is_live(&b).await;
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
    // Her first control action took the free lease.
    b.until(5.0, "the lease hers", "return window.sixthfinger.lease?.mine === true").await;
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
        r"return /^from capture: decision \d+\.\d \/ \d+\.\d ms · servo \d+\.\d \/ \d+\.\d ms$/.test(document.querySelector('#latency').textContent)",
    )
    .await;
    // The rating thread's time per frame and the frames it skipped (a busy machine may make it
    // skip some), flagged when it did.
    b.until(
        3.0,
        "rating shown",
        r"const e = document.querySelector('#rating'), m = /^\d+\.\d \/ \d+\.\d ms · (\d+) skipped$/.exec(e.textContent); return !!m && e.classList.contains('warn') === (m[1] !== '0')",
    )
    .await;
    b.screenshot("dashboard-holding").await;
    // The step rule is one of the grip settings, loaded into its select.
    assert_eq!(b.js("return document.querySelector('#set-force_policy').value").await, "fixed");
    b.js("document.querySelector('#settings-form').scrollIntoView()").await;
    b.screenshot("dashboard-settings").await;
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

    // The patient's virtual button in the Simulator panel: a press starts, the next releases.
    b.until(
        3.0,
        "the button shown connected",
        "return document.querySelector('#button-status').textContent.startsWith(\"connected (simulator's virtual button)\") \
         && document.querySelector('#button-enabled').checked",
    )
    .await;
    b.click("#sim-panel summary").await;
    b.press_and_hold("#sim-button", 150).await;
    b.until(5.0, "holding after the button's press", &state_is("holding")).await;
    b.until(
        3.0,
        "the press shown",
        "return /· last [0-9:.]+: press: started grasp #\\d+$/.test(document.querySelector('#button-status').textContent)",
    )
    .await;
    b.screenshot("dashboard-button").await;
    b.js("document.querySelector('#button-line').scrollIntoView({block: 'center'})").await;
    b.screenshot("dashboard-button-status").await;
    b.press_and_hold("#sim-button", 150).await;
    b.until(5.0, "idle after the button's second press", &state_is("idle")).await;
    // Switched off from the dashboard: the next press does nothing.
    b.click("#button-enabled").await;
    let mut off = s.state().await;
    for _ in 0..50 {
        if off["settings"]["patient_button"] == false {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
        off = s.state().await;
    }
    assert_eq!(off["settings"]["patient_button"], false, "the switch turned the button off: {off}");
    b.press_and_hold("#sim-button", 150).await;
    b.until(
        3.0,
        "the ignored press shown",
        "return document.querySelector('#button-status').textContent.includes('switched off')",
    )
    .await;
    assert_eq!(s.state().await["state"], "idle");

    // The results page: the logged trial's rate with its interval, and the CSV downloads.
    b.goto(&s.url("/stats")).await;
    b.until(
        5.0,
        "the rate and its interval",
        "const t = document.querySelector('.stats-table'); return t && t.textContent.includes('water bottle') \
         && t.textContent.includes('21–100 %')",
    )
    .await;
    b.until(5.0, "the CSV links", "return document.querySelectorAll('.export-links a[download]').length === 2").await;
    b.screenshot("results").await;

    // A therapy session opened and closed on the dashboard (tests/sessions.rs: what joins it).
    b.goto(&s.url("/")).await;
    b.until(5.0, "the session form", "return !document.querySelector('#therapy-form').hidden").await;
    // The patient added as a therapist adds one, under the grasp card's patient picker.
    b.js("document.querySelector('#patient-add-form').closest('details').open = true").await;
    b.type_into("#patient-add-form input[name=code]", "P-100").await;
    b.click("#patient-add-form button[type=submit]").await;
    b.until(
        5.0,
        "the patient offered",
        "return [...document.querySelectorAll('#therapy-patient option')].some(o => o.textContent === 'P-100')",
    )
    .await;
    b.click("#therapy-form button[type=submit]").await;
    b.until(
        5.0,
        "a missing patient named",
        "return document.querySelector('#therapy-patient').classList.contains('invalid')",
    )
    .await;
    b.js("const s = document.querySelector('#therapy-patient'); \
         s.value = [...s.options].find(o => o.textContent === 'P-100').value; s.dispatchEvent(new Event('change'))")
        .await;
    b.click("#therapy-form input[value=left]").await;
    b.click("#therapy-form button[type=submit]").await;
    b.until(
        5.0,
        "the open session shown",
        "const p = document.querySelector('#therapy-summary'); return !document.querySelector('#therapy-open').hidden \
         && p.textContent.startsWith('P-100 · left hand')",
    )
    .await;
    let (_, current) = s.get("/api/v1/sessions/current").await;
    assert_eq!(current["patient_code"], "P-100", "{current}");
    b.screenshot("dashboard-session").await;
    b.click("#therapy-close").await;
    b.until(5.0, "the form again", "return !document.querySelector('#therapy-form').hidden").await;
    let (_, current) = s.get("/api/v1/sessions/current").await;
    assert!(current.is_null(), "closed: {current}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_first_run_link_makes_the_first_admin_in_chromium() {
    the_first_run_link_makes_the_first_admin(Kind::Chromium).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_first_run_link_makes_the_first_admin_in_firefox() {
    the_first_run_link_makes_the_first_admin(Kind::Firefox).await;
}

/// A fresh service: the link it prints signs in `admin`, who has no password yet, chooses one,
/// adds an account and a token on the accounts page, revokes the token, and signs out and in.
async fn the_first_run_link_makes_the_first_admin(kind: Kind) {
    let _one = ONE_AT_A_TIME.lock().await;
    let s = common::start().await;
    let link = s.running.first_run_link.clone().expect("no account yet: the service has a first-run link");
    // The harness's token is used once, so that the tokens table has a last-used time to show.
    assert_eq!(s.get("/api/v1/state").await.0, 200);
    let Some(b) = Browser::launch(kind).await else { return };
    b.goto(&link).await;
    b.at("/").await;
    dashboard_is_live(&b).await;
    assert_eq!(b.js("return document.querySelector('#who').dataset.user").await, "admin");
    assert_eq!(b.js("return document.querySelector('#who').dataset.role").await, "admin");
    assert!(b.shown("#first-password").await, "the banner asks for a password");
    assert!(b.shown("#start").await, "an admin controls the finger");
    b.screenshot("first-run").await;

    b.type_into("#first-password-value", "short").await;
    b.click("#first-password button[type=submit]").await;
    b.until(
        5.0,
        "the too-short password refused",
        "const e = document.querySelector('#first-password-error'); return !e.hidden && /8 to 256 characters/.test(e.textContent)",
    )
    .await;
    b.type_into("#first-password-value", &password_of("admin")).await;
    b.click("#first-password button[type=submit]").await;
    // The page reloads without the banner.
    b.until(
        5.0,
        "the banner gone",
        "return document.readyState === 'complete' && !document.querySelector('#first-password')",
    )
    .await;
    dashboard_is_live(&b).await;

    // The accounts page: an account, its password set again, a token shown once and revoked.
    b.click("nav a[href='/admin']").await;
    b.at("/admin").await;
    b.until(
        3.0,
        "the harness token's last use shown as a local time",
        "const td = document.querySelector('#tokens td[data-ms]:not([data-ms=\"\"])'); \
         return !!td && /\\d\\d:\\d\\d/.test(td.textContent)",
    )
    .await;
    b.type_into("#new-username", "olga").await;
    b.js("document.querySelector('#new-role').value = 'observer'").await;
    b.type_into("#new-password", "olga-first-1").await;
    b.click("#user-form button[type=submit]").await;
    b.until(
        5.0,
        "olga listed",
        "return document.querySelector('#users tr[data-user=\"olga\"]')?.textContent.includes('observer') ?? false",
    )
    .await;
    b.click("#users button[data-action='passwd'][data-user='olga']").await;
    b.until(2.0, "the password dialog open", "return document.querySelector('#passwd-dialog').open").await;
    b.type_into("#passwd-value", &password_of("olga")).await;
    b.click("#passwd-form button[type=submit]").await;
    b.until(5.0, "the password dialog closed", "return !document.querySelector('#passwd-dialog').open").await;
    signed_in_client(&s, "olga").await;

    b.type_into("#new-token-name", "ward-script").await;
    b.click("#token-form button[type=submit]").await;
    b.until(
        5.0,
        "the new token shown and listed",
        "return !document.querySelector('#new-token').hidden && !!document.querySelector('#tokens tr[data-token=\"ward-script\"]')",
    )
    .await;
    let token = b.js("return document.querySelector('#new-token-value').textContent").await;
    let token = token.as_str().unwrap().to_string();
    assert!(token.starts_with("sf_"), "{token}");
    let with_token = |t: &str| common::client_with(t).get(s.url("/api/v1/state")).send();
    assert_eq!(with_token(&token).await.unwrap().status(), 200, "the new token works");
    b.screenshot("admin").await;

    b.click("#tokens button[data-action='revoke-token'][data-token='ward-script']").await;
    b.until(2.0, "asked to confirm", "return document.querySelector('#confirm-dialog').open").await;
    b.click("#confirm-ok").await;
    b.until(5.0, "the token gone", "return !document.querySelector('#tokens tr[data-token=\"ward-script\"]')").await;
    assert_eq!(with_token(&token).await.unwrap().status(), 401, "a revoked token is refused");

    b.click("#sign-out").await;
    b.at("/signin").await;
    b.sign_in(&s, "admin", &password_of("admin")).await;
    assert!(!b.shown("#first-password").await, "admin has a password now");
    dashboard_is_live(&b).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_observer_watches_without_controls_in_chromium() {
    an_observer_watches_without_controls(Kind::Chromium).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_observer_watches_without_controls_in_firefox() {
    an_observer_watches_without_controls(Kind::Firefox).await;
}

/// An observer gets the image, the plots, the events and the trials, and the E-STOP, but no
/// control; when their account is removed the page stays, says so, and its E-STOP still works.
async fn an_observer_watches_without_controls(kind: Kind) {
    let _one = ONE_AT_A_TIME.lock().await;
    let s = common::start().await;
    let admin = s.client(Role::Admin).await;
    add_account(&s, &admin, "olga", "observer").await;
    let Some(b) = Browser::launch(kind).await else { return };
    b.sign_in(&s, "olga", &password_of("olga")).await;
    dashboard_is_live(&b).await;
    for watched in ["#tactile", "#current-chart", "#events", "#trials", "#estop"] {
        assert!(b.shown(watched).await, "an observer sees {watched}");
    }
    for control in ["#start", "#release", "#object", "#settings-form", "#trial-form", "#sim-panel"] {
        assert!(!b.shown(control).await, "an observer has no {control}");
    }
    b.screenshot("dashboard-observer").await;
    b.click("#estop").await;
    b.until(3.0, "the e-stop sent", "return document.querySelector('#control-status').textContent === 'E-STOP sent'")
        .await;

    let r = admin.delete(s.url("/api/v1/users/olga")).header("content-type", "application/json").send().await.unwrap();
    assert_eq!(r.status(), 200);
    // The bedside page stays, with its E-STOP: a banner says the session ended and links to the
    // sign-in page, to come back to the dashboard.
    b.until(
        10.0,
        "the session-ended banner",
        "const a = document.querySelector('#session-ended a'); \
         return location.pathname === '/' && !!a && new URL(a.href).pathname === '/signin' \
         && new URL(a.href).searchParams.get('next') === '/'",
    )
    .await;
    b.js("document.querySelector('#control-status').textContent = ''").await;
    b.click("#estop").await;
    b.until(
        3.0,
        "the e-stop sent without a session",
        "return document.querySelector('#control-status').textContent === 'E-STOP sent'",
    )
    .await;
    b.screenshot("dashboard-session-ended").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_therapist_takes_over_control_in_chromium() {
    a_second_therapist_takes_over_control(Kind::Chromium).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_therapist_takes_over_control_in_firefox() {
    a_second_therapist_takes_over_control(Kind::Firefox).await;
}

/// Tess runs a grasp and so holds control; Theo, elsewhere, takes it over: her page names him,
/// locks her controls but the E-STOP, and offers to take it back, which she does.
async fn a_second_therapist_takes_over_control(kind: Kind) {
    let _one = ONE_AT_A_TIME.lock().await;
    let s = common::start().await;
    let admin = s.client(Role::Admin).await;
    add_account(&s, &admin, "tess", "therapist").await;
    add_account(&s, &admin, "theo", "therapist").await;
    let Some(b) = Browser::launch(kind).await else { return };
    b.sign_in(&s, "tess", &password_of("tess")).await;
    dashboard_is_live(&b).await;
    assert!(!b.shown("#lease-banner").await, "a free lease needs no banner");
    b.click("#start").await;
    b.until(5.0, "holding shown", &state_is("holding")).await;
    b.click("#release").await;
    b.until(5.0, "idle after release", &state_is("idle")).await;
    b.until(5.0, "the lease hers", "return window.sixthfinger.lease?.mine === true").await;

    let theo = signed_in_client(&s, "theo").await;
    let r = theo.post(s.url("/api/v1/lease")).json(&json!({"take_over": true})).send().await.unwrap();
    assert_eq!(r.status(), 200);
    b.until(
        5.0,
        "Controlled by theo",
        "const b = document.querySelector('#lease-banner'); return !b.hidden && b.textContent.includes('Controlled by theo')",
    )
    .await;
    b.until(
        2.0,
        "the take-over told",
        "return document.querySelector('#notices').textContent.includes('theo took over control')",
    )
    .await;
    assert_eq!(b.js("return window.sixthfinger.lease.holder.name").await, "theo");
    assert_eq!(b.js("return document.querySelector('#state').textContent").await, "idle");
    for locked in ["#start", "#release", "#settings-form button[type=submit]", "#trial-form button[type=submit]"] {
        let script = format!("return document.querySelector('{locked}').matches(':disabled')");
        assert_eq!(b.js(&script).await, true, "{locked} is locked while theo has control");
    }
    assert_eq!(b.js("return document.querySelector('#start').title").await, "Controlled by theo");
    assert_eq!(b.js("return document.querySelector('#estop').disabled").await, false, "the E-STOP always works");
    b.screenshot("dashboard-lease-held").await;

    b.click("#take-over").await;
    b.until(3.0, "the banner gone", "return document.querySelector('#lease-banner').hidden").await;
    b.until(3.0, "Start offered again", "return !document.querySelector('#start').disabled").await;
    assert_eq!(b.js("return window.sixthfinger.lease.mine").await, true);
    let r = theo.post(s.url("/api/v1/grasp/start")).json(&json!({})).send().await.unwrap();
    assert_eq!(r.status(), 403);
    let e: Value = r.json().await.unwrap();
    assert_eq!(e["error"]["code"], "lease_held", "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("tess"), "{e}");
}
