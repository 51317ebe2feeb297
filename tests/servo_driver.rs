//! The real MX-64 driver against the virtual MX-64 on a pseudo-terminal: the whole finger cycle
//! through the serial port, and every injected fault surfacing as a typed error at once.

use sixthfinger::servo::bus::{Bus, SerialPort};
use sixthfinger::servo::finger::{Mx64Finger, Profile};
use sixthfinger::servo::mx64::TendonRange;
use sixthfinger::servo::{ActuatorError, FingerActuator, HardwareAlert};
use sixthfinger::sim::Config as SimConfig;
use sixthfinger::sim::{mx64::VirtualMx64, pty::PtyServo, Sim, SimCommand, SimFaults};
use sixthfinger::units::{Closure, Milliamps};
use std::time::{Duration, Instant};

struct Rig {
    sim: Sim,
    servo: Option<PtyServo>,
    finger: Mx64Finger<SerialPort>,
}

fn virtual_servo() -> (Sim, PtyServo) {
    let sim = Sim::new(&SimConfig::default(), Instant::now());
    let servo = PtyServo::spawn(VirtualMx64::new(sim.clone(), 1, TendonRange::default()), sim.clone()).unwrap();
    (sim, servo)
}

fn rig() -> Rig {
    let (sim, servo) = virtual_servo();
    let port = SerialPort::open(&servo.path().to_string_lossy(), 1_000_000).unwrap();
    let finger = Mx64Finger::init(
        Bus::new(port, Duration::ZERO),
        1,
        TendonRange::default(),
        Milliamps(2000),
        Profile::default(),
    )
    .unwrap();
    Rig { sim, servo: Some(servo), finger }
}

fn settle(f: &mut Mx64Finger<SerialPort>, ms: u64) -> sixthfinger::servo::ActuatorStatus {
    std::thread::sleep(Duration::from_millis(ms));
    f.read_status(Instant::now()).unwrap()
}

#[test]
fn the_full_finger_cycle_through_the_serial_port() {
    let mut r = rig();
    let f = &mut r.finger;
    assert!(f.name().contains("ID 1"), "{}", f.name());
    let s = f.read_status(Instant::now()).unwrap();
    assert!(!s.torque_enabled && s.closure.0 < 0.01, "starts open with torque off: {s:?}");

    f.set_goal_current(Milliamps(150)).unwrap();
    f.set_goal_position(Closure::CLOSED).unwrap();
    f.enable().unwrap();
    let s = settle(f, 600);
    assert!((0.55..0.6).contains(&s.closure.0), "closed onto the object: {s:?}");
    assert!((110..=190).contains(&s.present_current.0), "approach current: {s:?}");

    f.set_goal_current(Milliamps(500)).unwrap();
    let s = settle(f, 300);
    assert!((450..=540).contains(&s.present_current.0), "grip at 500 mA: {s:?}");
    f.set_goal_current(Milliamps(800)).unwrap();
    let s = settle(f, 300);
    assert!((740..=840).contains(&s.present_current.0), "grip raised to 800 mA: {s:?}");

    f.set_goal_position(Closure::OPEN).unwrap();
    let s = settle(f, 700);
    assert!(s.closure.0 < 0.02, "opened: {s:?}");
    f.disable().unwrap();
    assert!(!f.read_status(Instant::now()).unwrap().torque_enabled);
}

fn inject(sim: &Sim, faults: SimFaults) {
    sim.apply(&SimCommand::SetFaults(faults));
}

#[test]
fn a_silent_servo_is_a_no_response_error_on_the_next_read() {
    let mut r = rig();
    inject(&r.sim, SimFaults { servo_silent: true, ..Default::default() });
    let t0 = Instant::now();
    let e = r.finger.read_status(Instant::now()).unwrap_err();
    assert!(matches!(e, ActuatorError::NoResponse(_)), "{e}");
    assert!(e.to_string().contains("READ") && e.to_string().contains("ID 1"), "names the instruction and ID: {e}");
    // The driver's own timeout is a few ms (see `timeout_for`); the bound here only tells it
    // from waiting out the port's default, with room for a busy CI machine.
    assert!(t0.elapsed() < Duration::from_millis(200), "gave up within its timeout: {:?}", t0.elapsed());
    inject(&r.sim, SimFaults::default());
    r.finger.read_status(Instant::now()).unwrap();
}

#[test]
fn a_corrupted_answer_is_a_link_error() {
    let mut r = rig();
    inject(&r.sim, SimFaults { servo_corrupt_crc: true, ..Default::default() });
    let e = r.finger.read_status(Instant::now()).unwrap_err();
    assert!(matches!(e, ActuatorError::Link(_)) && e.to_string().contains("checksum"), "{e}");
}

#[test]
fn overload_is_reported_as_an_alert_and_cleared_by_reboot() {
    let mut r = rig();
    r.finger.enable().unwrap();
    inject(&r.sim, SimFaults { servo_overload: true, ..Default::default() });
    let s = r.finger.read_status(Instant::now()).unwrap();
    assert_eq!(s.alert, Some(HardwareAlert::Overload));
    assert!(!s.torque_enabled, "the servo dropped torque");
    let e = r.finger.enable();
    assert!(e.is_err(), "no torque while the overload persists");
    inject(&r.sim, SimFaults::default());
    r.finger.read_status(Instant::now()).unwrap();
    r.finger.enable().unwrap();
    let s = r.finger.read_status(Instant::now()).unwrap();
    assert!(s.torque_enabled && s.alert.is_none(), "rebooted and torque back: {s:?}");
}

#[test]
fn an_unplugged_adapter_is_a_link_error() {
    let mut r = rig();
    drop(r.servo.take());
    let e = r.finger.read_status(Instant::now()).unwrap_err();
    assert!(matches!(e, ActuatorError::Link(_) | ActuatorError::NoResponse(_)), "{e}");
}

#[test]
fn a_servo_speaking_protocol_1_is_named_with_the_fix() {
    let (_sim, servo) = virtual_servo();
    let path = servo.path().to_string_lossy().into_owned();
    {
        // Switch it to Protocol 1.0, as a misconfigured servo would be.
        let mut bus = Bus::new(SerialPort::open(&path, 1_000_000).unwrap(), Duration::ZERO);
        bus.write(1, sixthfinger::servo::mx64::PROTOCOL_TYPE.addr, &[1]).unwrap();
    }
    let bus = Bus::new(SerialPort::open(&path, 1_000_000).unwrap(), Duration::ZERO);
    let e = Mx64Finger::init(bus, 1, TendonRange::default(), Milliamps(2000), Profile::default())
        .err()
        .expect("init refuses");
    assert!(e.to_string().contains("answers Protocol 1.0") && e.to_string().contains("DYNAMIXEL Wizard"), "{e}");
}

#[test]
fn devices_finds_the_virtual_servo() {
    use std::io::{BufRead, BufReader};
    let mut servo = std::process::Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["sim", "servo", "--id", "7"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut path = String::new();
    BufReader::new(servo.stdout.take().unwrap()).read_line(&mut path).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["devices", "--port", path.trim(), "--baud", "1000000"])
        .output()
        .unwrap();
    let _ = servo.kill();
    let _ = servo.wait();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("ID 7 at 1000000 baud: MX-64(2.0)"), "{text}");
    assert!(text.contains("Cameras:"), "{text}");
}

#[test]
fn sync_read_and_sync_write_through_the_bus() {
    use sixthfinger::servo::mx64;
    let (_sim, servo) = virtual_servo();
    let mut bus = Bus::new(SerialPort::open(&servo.path().to_string_lossy(), 1_000_000).unwrap(), Duration::ZERO);
    bus.sync_write(mx64::GOAL_CURRENT.addr, 2, &[(1, &[0x64, 0x00]), (9, &[0x10, 0x00])]).unwrap();
    let back = bus.read(1, mx64::GOAL_CURRENT.addr, 2).unwrap();
    assert_eq!(mx64::GOAL_CURRENT.decode(&back.params), 100, "only ID 1's slice applies");
    let answers = bus.sync_read(mx64::STATUS_BLOCK_START, mx64::STATUS_BLOCK_LEN, &[1]).unwrap();
    assert_eq!(answers.len(), 1);
    assert_eq!(answers[0].params.len(), mx64::STATUS_BLOCK_LEN as usize);
    let e = bus.sync_read(mx64::STATUS_BLOCK_START, mx64::STATUS_BLOCK_LEN, &[1, 2]).unwrap_err();
    assert!(e.to_string().contains("ID 2") && e.to_string().contains("SYNC_READ"), "names the missing servo: {e}");
}

#[test]
fn a_fired_bus_watchdog_is_named_and_release_clears_it() {
    let (_sim, servo) = virtual_servo();
    let bus = Bus::new(SerialPort::open(&servo.path().to_string_lossy(), 1_000_000).unwrap(), Duration::ZERO);
    let finger = Mx64Finger::init(bus, 1, TendonRange::default(), Milliamps(2000), Profile::default()).unwrap();
    let mut finger = finger.with_bus_watchdog(Duration::from_millis(100)).unwrap();
    finger.enable().unwrap();
    finger.set_goal_current(Milliamps(300)).unwrap();
    finger.set_goal_position(Closure(0.8)).unwrap();
    // The host goes quiet for longer than the watchdog's time, as a hung service would.
    std::thread::sleep(Duration::from_millis(150));
    match finger.set_goal_current(Milliamps(400)) {
        Err(ActuatorError::Hardware(sixthfinger::servo::HardwareFault::Watchdog { timeout_ms: 100 })) => {}
        other => panic!("a goal after the watchdog fired is refused, named as such: {other:?}"),
    }
    let status = settle(&mut finger, 100);
    let again = settle(&mut finger, 200);
    assert!((again.closure.0 - status.closure.0).abs() < 0.01, "the servo stopped where it was: {status:?} {again:?}");
    // Release (torque off) and the next grasp's enable clear it; goals are taken again.
    finger.disable().unwrap();
    finger.enable().unwrap();
    finger.set_goal_current(Milliamps(400)).unwrap();
    finger.disable().unwrap();
}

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
