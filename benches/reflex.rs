//! The finger's reflex in the simulator: from the physical slip onset (when the simulated object
//! began to slide, between two frames as a rule) to the raised grip written to the servo
//! (`latency.slip_reaction_ms` of `GET /api/v1/state`, as `eval closed-loop` counts it), over
//! repeated
//! grasps of a cup that water is poured into, with varied masses, friction and pour times so
//! that the slips start at different phases of the frames and ticks.
//!
//! Run: `cargo bench --bench reflex` (release build, about a minute). The comparison rows, from
//! the same run: capture → grip written (`servo_ms`, the finger's own delay without the detector)
//! and one frame period (a frame the detector is sure of decides at once, any other on the second
//! frame over the threshold). For scale,
//! not measured here: the human slip reflex, 74 ± 9 ms (Johansson & Westling 1987).

#[path = "../tests/common/mod.rs"]
mod common;

use common::state_is;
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
    println!("simulated reflex over {GRASPS} grasps with a slip (baseline detectors, 25 fps, 10 ms tick)");
    println!(
        "  physical slip onset → grip raised on the servo: median {:.1} ms, p99 {:.1} ms ({} answered, {} unanswered)",
        f("slip_reaction_ms_median"),
        f("slip_reaction_ms_p99"),
        l["slips_answered"],
        l["slips_unanswered"]
    );
    println!("  grasps that ended before the grip was raised (object lost): {lost} of {GRASPS}");
    println!(
        "  baseline, capture → grip written (no detector delay): median {:.1} ms, p99 {:.1} ms",
        f("servo_ms_median"),
        f("servo_ms_p99")
    );
    println!("  one frame period (the wait for the first frame that shows the slip, 0–40 ms; an unsure slip waits for a second): 40.0 ms");
    println!(
        "  reaction − servo path = {:.1} ms ≈ {:.2} frame periods (the wait for the frame, and detection)",
        f("slip_reaction_ms_median") - f("servo_ms_median"),
        (f("slip_reaction_ms_median") - f("servo_ms_median")) / 40.0
    );
    println!("  for scale: the human slip reflex, 74 ± 9 ms (Johansson & Westling 1987; not measured here)");
    s.stop().await;
}
