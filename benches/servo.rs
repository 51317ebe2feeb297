//! Servo I/O over a pseudo-terminal against the virtual MX-64: one READ round trip, and one
//! control tick's servo I/O (Goal Current write + status-block read), through our driver and,
//! in the same run against the same virtual servo, through ROBOTIS's Python SDK.
//!
//! Run: `cargo bench --bench servo`. Targets: READ median ≤ 0.2 ms, tick I/O median ≤ 0.5 ms.

use sixthfinger::servo::bus::{Bus, SerialPort};
use sixthfinger::servo::finger::{Mx64Finger, Profile};
use sixthfinger::servo::mx64::{self, TendonRange};
use sixthfinger::servo::FingerActuator;
use sixthfinger::sim::Config as SimConfig;
use sixthfinger::sim::{mx64::VirtualMx64, pty::PtyServo, Sim};
use sixthfinger::units::Milliamps;
use std::path::Path;
#[path = "common/report.rs"]
mod report;
use report::{ms, Report};
use std::process::Command;
use std::time::{Duration, Instant};

const COUNT: usize = 2000;

fn stats(mut ms: Vec<f64>) -> (f64, f64) {
    ms.sort_by(f64::total_cmp);
    (ms[ms.len() / 2], ms[(ms.len() - 1) * 99 / 100])
}

fn timed(mut f: impl FnMut(usize)) -> (f64, f64) {
    let ms = (0..COUNT)
        .map(|i| {
            let t = Instant::now();
            f(i);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    stats(ms)
}

fn main() {
    let sim = Sim::new(&SimConfig::default(), Instant::now());
    let servo = PtyServo::spawn(VirtualMx64::new(sim.clone(), 1, TendonRange::default()), sim).unwrap();
    let path = servo.path().to_string_lossy().into_owned();

    let (ours_read, ours_tick) = {
        let mut bus = Bus::new(SerialPort::open(&path, 1_000_000).unwrap(), Duration::ZERO);
        // As the driver's init does: the factory Return Delay (500 µs) would dominate.
        bus.write(1, mx64::RETURN_DELAY_TIME.addr, &[0]).unwrap();
        for _ in 0..200 {
            bus.read(1, mx64::PRESENT_POSITION.addr, 4).unwrap();
        }
        let read = timed(|_| {
            bus.read(1, mx64::PRESENT_POSITION.addr, 4).unwrap();
        });
        let mut finger = Mx64Finger::init(bus, 1, TendonRange::default(), Milliamps(2000), Profile::default()).unwrap();
        let tick = timed(|i| {
            finger.set_goal_current(Milliamps(300 + (i % 50) as i32)).unwrap();
            finger.read_status(Instant::now()).unwrap();
        });
        (read, tick)
    };

    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/dynamixel-sdk-venv");
    let python = Command::new("bash").arg("tests/sdk/venv.sh").arg(&venv).output().expect("venv.sh runs");
    let python = String::from_utf8_lossy(&python.stdout).trim().to_string();
    let out = Command::new(&python)
        .arg("tests/sdk/bench_sdk.py")
        .arg(&path)
        .arg(COUNT.to_string())
        .output()
        .expect("the SDK benchmark runs");
    let sdk: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("SDK benchmark output: {e}: {}", String::from_utf8_lossy(&out.stderr)));
    let f = |k: &str| sdk[k].as_f64().unwrap();

    let mut report = Report::new(
        "servo",
        "cargo bench --bench servo",
        &[
            &format!("servo I/O on a pty, {COUNT} transactions"),
            "ours median",
            "ours p99",
            "ROBOTIS SDK median",
            "SDK p99",
            "SDK / ours (median)",
        ],
    );
    for (name, ours, key) in
        [("READ 4 bytes", ours_read, "read"), ("tick: Goal Current write + status-block read", ours_tick, "tick")]
    {
        let (median, p99) = (f(&format!("{key}_median_ms")), f(&format!("{key}_p99_ms")));
        report.row(vec![name.into(), ms(ours.0), ms(ours.1), ms(median), ms(p99), format!("{:.1}×", median / ours.0)]);
    }
    report.write();
}
