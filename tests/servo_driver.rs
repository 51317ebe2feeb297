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
