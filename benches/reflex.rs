//! The finger's reflex in the simulator: from the physical slip onset (when the simulated object
//! began to slide, between two frames as a rule) to the raised grip written to the servo
//! (`latency.slip_reaction_ms` of `GET /api/v1/state`, as `eval closed-loop` counts it), over
//! repeated
//! grasps of a cup that water is poured into, with varied masses, friction and pour times so
//! that the slips start at different phases of the frames and ticks.
//!
//! Run: `cargo bench --bench reflex` (release build, about a minute). The comparison rows, from
//! the same run: capture → grip written (`capture_to_servo_ms`, the finger's own delay without the detector)
//! and one frame period (a frame the detector is sure of decides at once, any other on the second
//! frame over the threshold). For scale,
//! not measured here: the human slip reflex, 74 ± 9 ms (Johansson & Westling 1987).

#[path = "../tests/common/mod.rs"]
mod common;

#[path = "common/report.rs"]
mod report;
use common::state_is;
use report::Report;
use serde_json::json;
use std::time::Duration;

const GRASPS: usize = 12;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let s = common::start().await;
    let ok = |(code, body): (u16, serde_json::Value)| assert!((200..300).contains(&code), "{code}: {body}");
    let mut lost = 0;
    for i in 0..GRASPS {
        // Masses and friction the grip can hold once raised (a 200 g cup with 250 g poured in
        // needs about 920 mA at μ 0.6; the cap is 1500 mA).
        let mass = 180.0 + 5.0 * i as f64;
        let friction = 0.6 + 0.01 * (i % 6) as f64;
        ok(s.put("/api/v1/sim/object", json!({"mass_g": mass, "friction": friction})).await);
        ok(s.press("/api/v1/grasp/start").await);
        s.wait_for(5.0, "holding", |t| state_is(t, "holding")).await;
        // Let the grip settle, then pour: the slip starts at a phase of its own.
        tokio::time::sleep(Duration::from_millis(300 + 7 * i as u64)).await;
        let answered = s.state().await["latency"]["slips_answered"].as_u64().unwrap();
        ok(s.post("/api/v1/sim/pour", json!({"grams": 200 + 5 * i})).await);
        let t = s
            .wait_for(5.0, "answered slip or an ended grasp", |t| {
                t["latency"]["slips_answered"].as_u64().unwrap() > answered || !t["grasp_id"].is_i64()
            })
            .await;
        if !t["grasp_id"].is_i64() {
            lost += 1;
            continue;
        }
        s.wait_for(5.0, "holding again", |t| state_is(t, "holding")).await;
        ok(s.press("/api/v1/grasp/release").await);
        s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
    }
    let l = s.state().await["latency"].clone();
    let f = |k: &str| l[k].as_f64().unwrap();
    let mut report = Report::new(
        "reflex",
        "cargo bench --bench reflex",
        &[&format!("simulated reflex, {GRASPS} grasps with a slip (baseline detectors)"), "median", "p99", "note"],
    );
    let cell = |v: f64| report::ms(v);
    report.row(vec![
        "physical slip onset → grip raised on the servo".into(),
        cell(f("slip_reaction_ms_median")),
        cell(f("slip_reaction_ms_p99")),
        format!(
            "{} answered, {} unanswered; {lost} of {GRASPS} objects lost before the grip rose",
            l["slips_answered"], l["slips_unanswered"]
        ),
    ]);
    report.row(vec![
        "from capture: a frame → the grip change it prompted, written".into(),
        cell(f("capture_to_servo_ms_median")),
        cell(f("capture_to_servo_ms_p99")),
        "the finger's own delay, without the wait for the frame or the detector".into(),
    ]);
    report.row(vec![
        "one frame period".into(),
        "40 ms".into(),
        "—".into(),
        "the wait for the first frame that shows the slip is 0–40 ms; an unsure slip waits for a second".into(),
    ]);
    report.row(vec![
        "for scale: the human slip reflex".into(),
        "74 ± 9 ms".into(),
        "—".into(),
        "Johansson & Westling 1987; not measured here".into(),
    ]);
    report.write();
    s.stop().await;
}
