//! The finger's reflex in the simulator: from the simulator's true slip onset to the raised grip
//! written to the servo (`latency.slip_reaction_ms` of `GET /api/v1/state`), over repeated
//! grasps of a cup that water is poured into, with varied masses, friction and pour times so
//! that the slips start at different phases of the frames and ticks.
//!
//! Run: `cargo bench --bench reflex` (release build, about a minute). The comparison rows, from
//! the same run: capture → grip written (`servo_ms`, the finger's own delay without the detector)
//! and one frame period (the slip gate fires on its second frame over the threshold). For scale,
//! not measured here: the human slip reflex, 74 ± 9 ms (Johansson & Westling 1987).

use serde_json::{json, Value};
#[path = "common/server.rs"]
mod server;
use std::time::{Duration, Instant};

const GRASPS: usize = 12;

async fn state(http: &reqwest::Client, base: &str) -> Value {
    http.get(format!("{base}/api/v1/state")).send().await.unwrap().json().await.unwrap()
}

async fn post(http: &reqwest::Client, base: &str, path: &str, body: Value) -> Value {
    let r = http.post(format!("{base}{path}")).json(&body).send().await.unwrap();
    assert!(r.status().is_success(), "{path}: {}", r.status());
    r.json().await.unwrap()
}

/// Waits up to `secs` for the state to satisfy `done`.
async fn until(http: &reqwest::Client, base: &str, secs: f64, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    let t0 = Instant::now();
    loop {
        let s = state(http, base).await;
        if done(&s) {
            return s;
        }
        assert!(t0.elapsed().as_secs_f64() < secs, "no {what} within {secs} s: {s}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let server = server::start().await;
    let base = format!("http://{}", server.running.addr);
    let http = reqwest::Client::new();
    let is = |s: &Value, state: &str| s["state"] == state;

    let mut lost = 0;
    for i in 0..GRASPS {
        // Masses and friction the grip can hold once raised (a 200 g cup with 250 g poured in
        // needs about 1150 mA at μ 0.6; the cap is 1500 mA).
        let mass = 180.0 + 5.0 * i as f64;
        let friction = 0.6 + 0.01 * (i % 6) as f64;
        let http_put = http.put(format!("{base}/api/v1/sim/object"));
        let r = http_put.json(&json!({"mass_g": mass, "friction": friction})).send().await.unwrap();
        assert!(r.status().is_success());
        post(&http, &base, "/api/v1/grasp/start", json!({})).await;
        until(&http, &base, 5.0, "holding", |s| is(s, "holding")).await;
        // Let the grip settle, then pour: the slip starts at a phase of its own.
        tokio::time::sleep(Duration::from_millis(300 + 7 * i as u64)).await;
        let answered = state(&http, &base).await["latency"]["slips_answered"].as_u64().unwrap();
        post(&http, &base, "/api/v1/sim/pour", json!({"grams": 200 + 5 * i})).await;
        let s = until(&http, &base, 5.0, "answered slip or an ended grasp", |s| {
            s["latency"]["slips_answered"].as_u64().unwrap() > answered || !s["grasp_id"].is_i64()
        })
        .await;
        if !s["grasp_id"].is_i64() {
            lost += 1;
            continue;
        }
        until(&http, &base, 5.0, "holding again", |s| is(s, "holding")).await;
        post(&http, &base, "/api/v1/grasp/release", json!({})).await;
        until(&http, &base, 5.0, "idle", |s| is(s, "idle")).await;
    }
    let l = state(&http, &base).await["latency"].clone();
    let f = |k: &str| l[k].as_f64().unwrap();
    println!("simulated reflex over {GRASPS} grasps with a slip (baseline detectors, 25 fps, 10 ms tick)");
    println!(
        "  true slip onset → grip raised on the servo: median {:.1} ms, p99 {:.1} ms ({} answered, {} unanswered)",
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
    println!("  one frame period (the slip gate's second frame): 40.0 ms");
    println!(
        "  reaction − servo path = {:.1} ms ≈ {:.2} frame periods of detection",
        f("slip_reaction_ms_median") - f("servo_ms_median"),
        (f("slip_reaction_ms_median") - f("servo_ms_median")) / 40.0
    );
    println!("  for scale: the human slip reflex, 74 ± 9 ms (Johansson & Westling 1987; not measured here)");
    server.running.stop().await.unwrap();
}
