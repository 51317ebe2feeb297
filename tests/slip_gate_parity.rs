//! One slip-event rule: the service's gates and slip-event counter (`perception::gate`) and the
//! training's (`models/train/slip_gate.py`, which reads `models/slip_gate.json`) decide the same on
//! the same probability sequences, frame by frame.
//!
//! Outside CI, no `python3` skips with a message; in CI it fails.

use serde_json::{json, Value};
use sixthfinger::perception::{Gates, SlipEvents};
use std::io::Write;
use std::process::{Command, Stdio};

/// A probability sequence with runs, so that the gates turn on and off: levels on a grid of odd
/// multiples of 0.025, which no threshold or off level of the test lands on, so f32 and f64
/// comparisons cannot differ.
fn sequence(seed: &mut u64, len: usize) -> Vec<f32> {
    let mut next = || {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*seed >> 33) as u32
    };
    let mut out = Vec::with_capacity(len);
    while out.len() < len {
        let level = (2 * (next() % 20) + 1) as f32 * 0.025;
        let run = 1 + next() % 7;
        out.extend(std::iter::repeat_n(level, run as usize));
    }
    out.truncate(len);
    out
}

/// The Rust rule over one sequence: (contact, slipping, events) per frame.
fn rust_decisions(touch: &[f32], slip: &[f32], thresholds: (f32, f32), settle: u32) -> [Vec<u8>; 3] {
    let (mut gates, mut events) = (Gates::default(), SlipEvents::default());
    let mut contact_frames = 0;
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    for (&t, &s) in touch.iter().zip(slip) {
        let (in_contact, slipping) = gates.update(t, s, thresholds.0, thresholds.1);
        contact_frames = if in_contact { contact_frames + 1 } else { 0 };
        let counts = events.update(slipping, contact_frames > settle);
        for (o, v) in out.iter_mut().zip([in_contact, slipping, counts]) {
            o.push(v as u8);
        }
    }
    out
}

/// The Python rule over `sequences` (touch, slip), one answer per sequence.
fn python_decisions(sequences: &[(Vec<f32>, Vec<f32>)], thresholds: (f32, f32), settle: u32) -> Option<Vec<Value>> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/models/train/slip_gate.py");
    let mut child = Command::new("python3").arg(script).stdin(Stdio::piped()).stdout(Stdio::piped()).spawn().ok()?;
    let request = json!({
        "touch_threshold": thresholds.0, "slip_threshold": thresholds.1, "settle_frames": settle,
        "sequences": sequences.iter().map(|(t, s)| json!({"touch": t, "slip": s})).collect::<Vec<_>>(),
    });
    child.stdin.take().unwrap().write_all(request.to_string().as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "slip_gate.py failed: {}", String::from_utf8_lossy(&out.stderr));
    Some(String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect())
}

#[test]
fn the_service_and_the_training_count_the_same_slip_events() {
    let mut seed = 7u64;
    let settle = 5;
    let mut events = 0;
    for thresholds in [(0.5, 0.5), (0.4, 0.6), (0.6, 0.4)] {
        let sequences: Vec<_> = (0..100)
            .map(|i| {
                let len = 10 + i % 90;
                (sequence(&mut seed, len), sequence(&mut seed, len))
            })
            .collect();
        let Some(answers) = python_decisions(&sequences, thresholds, settle) else {
            assert!(std::env::var_os("CI").is_none(), "python3 is needed in CI");
            eprintln!("SKIPPED: python3 is not installed");
            return;
        };
        assert_eq!(answers.len(), sequences.len());
        for ((touch, slip), answer) in sequences.iter().zip(&answers) {
            let [contact, slipping, counted] = rust_decisions(touch, slip, thresholds, settle);
            let python = |key: &str| -> Vec<u8> {
                answer[key].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u8).collect()
            };
            let case = format!("thresholds {thresholds:?}, touch {touch:?}, slip {slip:?}");
            assert_eq!(contact, python("contact"), "contact: {case}");
            assert_eq!(slipping, python("slipping"), "slipping: {case}");
            assert_eq!(counted, python("events"), "slip events: {case}");
            let first = counted.iter().position(|&e| e == 1);
            assert_eq!(answer["first_alarm"].as_u64().map(|f| f as usize), first, "first alarm: {case}");
            events += counted.iter().filter(|&&e| e == 1).count();
        }
    }
    assert!(events > 50, "the sequences must make slip events for the comparison to mean anything: {events}");
}
