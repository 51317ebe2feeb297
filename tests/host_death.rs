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
    use std::io::BufRead;
    let config = dir.join("servo.toml");
    std::fs::write(
        &config,
        format!("[server]\nbind = \"127.0.0.1:0\"\n[hardware]\nservo = \"mx64\"\n[servo]\nport = \"{port}\"\nbaud = 1000000\n"),
    )
    .unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["serve", "--config", config.to_str().unwrap(), "--data-dir", dir.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let Some(line) = lines.next() else {
            // A busy host can make the other process's virtual servo miss the driver's PING
            // deadline, which is a real servo's: try again, as a supervisor would.
            assert!(attempt < 3, "the service did not start on the virtual servo (see its log above)");
            let _ = child.wait();
            return serve_attempt(dir, port, attempt + 1);
        };
        let line = line.unwrap();
        if let Some(at) = line.find("http://") {
            let rest = &line[at + "http://".len()..];
            break rest.split('/').next().unwrap().to_string();
        }
    };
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
        let deadline = Instant::now() + Duration::from_secs(5);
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
            mx64::current_to_raw(sixthfinger::control::settings::GraspSettings::default().approach_current_ma);
        assert_eq!(register(&port, &mx64::GOAL_CURRENT), approach, "hang={hang}: at the approach current");
    }
    servo.kill().unwrap();
    servo.wait().unwrap();
}
