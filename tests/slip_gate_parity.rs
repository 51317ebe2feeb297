//! One slip-event rule: the service's gates and slip-event counter (`perception::gate`) and the
//! training's (`models/train/slip_gate.py`, which reads `models/slip_gate.json`) decide the same on
//! the same probability sequences, frame by frame, with frames the slip detector is sure of among
//! them.
//!
//! Outside CI, no `python3` skips with a message; in CI it fails.

use serde_json::{json, Value};
use sixthfinger::perception::{Gates, Ratings, SlipEvents};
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

/// One sequence: the touch and slip probabilities and where the slip detector is sure.
struct Sequence {
    touch: Vec<f32>,
    slip: Vec<f32>,
    sure: Vec<bool>,
}

/// The Rust rule over one sequence: (contact, slipping, events) per frame. Slip is watched as
/// `sixthfinger eval slip` watches it: past the settle time, or from a sure slip on.
fn rust_decisions(seq: &Sequence, thresholds: (f32, f32), settle: u32) -> [Vec<u8>; 3] {
    let (mut gates, mut events) = (Gates::default(), SlipEvents::default());
    let (mut contact_frames, mut watching) = (0, false);
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    for ((&touch, &slip), &slip_sure) in seq.touch.iter().zip(&seq.slip).zip(&seq.sure) {
        let p = gates.decide(Ratings { touch, slip, slip_sure }, thresholds.0, thresholds.1);
        contact_frames = if p.in_contact { contact_frames + 1 } else { 0 };
        watching = p.in_contact && (watching || p.sure || contact_frames > settle);
        let counts = events.update(p.slipping, watching);
        for (o, v) in out.iter_mut().zip([p.in_contact, p.slipping, counts]) {
            o.push(v as u8);
        }
    }
    out
}

/// The Python rule over `sequences`, one answer per sequence.
fn python_decisions(sequences: &[Sequence], thresholds: (f32, f32), settle: u32) -> Option<Vec<Value>> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/models/train/slip_gate.py");
    let mut child = Command::new("python3").arg(script).stdin(Stdio::piped()).stdout(Stdio::piped()).spawn().ok()?;
    let request = json!({
        "touch_threshold": thresholds.0, "slip_threshold": thresholds.1, "settle_frames": settle,
        "sequences": sequences
            .iter()
            .map(|s| json!({"touch": s.touch, "slip": s.slip, "sure": s.sure.iter().map(|&b| b as u8).collect::<Vec<_>>()}))
            .collect::<Vec<_>>(),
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
    let (mut events, mut sure_onsets) = (0, 0);
    for thresholds in [(0.5, 0.5), (0.4, 0.6), (0.6, 0.4)] {
        let sequences: Vec<_> = (0..100)
            .map(|i| {
                let len = 10 + i % 90;
                let (touch, slip) = (sequence(&mut seed, len), sequence(&mut seed, len));
                // Sure where another sequence is high, so that sure frames fall on low and high
                // slip ratings alike; a third of the sequences have none.
                let sure = sequence(&mut seed, len).iter().map(|&p| i % 3 != 0 && p > 0.8).collect();
                Sequence { touch, slip, sure }
            })
            .collect();
        let Some(answers) = python_decisions(&sequences, thresholds, settle) else {
            assert!(std::env::var_os("CI").is_none(), "python3 is needed in CI");
            eprintln!("SKIPPED: python3 is not installed");
            return;
        };
        assert_eq!(answers.len(), sequences.len());
        for (seq, answer) in sequences.iter().zip(&answers) {
            let [contact, slipping, counted] = rust_decisions(seq, thresholds, settle);
            let python = |key: &str| -> Vec<u8> {
                answer[key].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u8).collect()
            };
            let case =
                format!("thresholds {thresholds:?}, touch {:?}, slip {:?}, sure {:?}", seq.touch, seq.slip, seq.sure);
            assert_eq!(contact, python("contact"), "contact: {case}");
            assert_eq!(slipping, python("slipping"), "slipping: {case}");
            assert_eq!(counted, python("events"), "slip events: {case}");
            let first = counted.iter().position(|&e| e == 1);
            assert_eq!(answer["first_alarm"].as_u64().map(|f| f as usize), first, "first alarm: {case}");
            events += counted.iter().filter(|&&e| e == 1).count();
            // Slip turned on in one frame: after a frame under the threshold, which two frames
            // in a row would have needed.
            sure_onsets += (1..slipping.len())
                .filter(|&t| slipping[t] == 1 && slipping[t - 1] == 0 && seq.slip[t - 1] < thresholds.1)
                .count();
        }
    }
    assert!(events > 50, "the sequences must make slip events for the comparison to mean anything: {events}");
    assert!(sure_onsets > 20, "the sequences must turn slip on from sure frames: {sure_onsets}");
}
