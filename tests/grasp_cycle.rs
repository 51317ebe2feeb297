//! The spine end to end, through the real server: a cup is grasped, water is poured in, the
//! finger feels the slip and squeezes harder until it holds, the therapist releases and logs the
//! trial, and the success rate appears.

mod common;

use common::state_is;
use serde_json::json;
use tokio::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

/// The tests that start a service share the two cores; the one that times the loop has them to
/// itself, or another test's grasp could delay a frame by as much as the tick it looks for.
static CORES: RwLock<()> = RwLock::const_new(());

async fn shared() -> RwLockReadGuard<'static, ()> {
    CORES.read().await
}

async fn alone() -> RwLockWriteGuard<'static, ()> {
    CORES.write().await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pouring_into_a_held_cup_raises_the_grip_until_it_holds() {
    let _cores = shared().await;
    let s = common::start().await;
    let (code, cup) = s.post("/api/v1/objects", json!({"name": "paper cup", "mass_g": 200})).await;
    assert_eq!(code, 201, "{cup}");
    let (code, patient) = s.post("/api/v1/patients", json!({"code": "P-001"})).await;
    assert_eq!(code, 201, "{patient}");
    let mut viewer = s.viewer("").await;
    viewer.until(5.0, "idle telemetry", |t| state_is(t, "idle")).await;

    let (code, started) =
        s.post("/api/v1/grasp/start", json!({"object_id": cup["id"], "patient_id": patient["id"]})).await;
    assert_eq!(code, 200, "{started}");
    let grasp_id = started["grasp_id"].as_i64().unwrap();
    let held = viewer.until(5.0, "holding", |t| state_is(t, "holding")).await;
    assert_eq!(held["grasp_id"], grasp_id);
    let initial = held["goal_current_ma"].as_i64().unwrap();
    assert_eq!(initial, 500, "the initial grip current of the default settings");
    assert!(viewer.has_event("touch"), "touch event seen: {:?}", viewer.events);
    // Hold a while: a 200 g cup at 500 mA must not slip.
    viewer.drain(1.0).await;
    assert!(!viewer.has_event("slip"), "no slip before pouring: {:?}", viewer.events);

    let (code, sim) = s.post("/api/v1/sim/pour", json!({"grams": 250})).await;
    assert_eq!(code, 200, "{sim}");
    assert_eq!(sim["object_mass_g"], 450.0);
    let regrip = viewer.until(5.0, "a raised grip", |t| t["goal_current_ma"].as_i64().unwrap() > initial).await;
    viewer.until_event(1.0, "slip").await;
    viewer.until_event(1.0, "force_step").await;
    let cap = regrip["settings"]["max_current_ma"].as_i64().unwrap();
    // Settled: holding, and the grip no longer changes for a second.
    let mut holding;
    let mut tries = 0;
    loop {
        holding = viewer
            .until(5.0, "holding again", |t| state_is(t, "holding") && t["goal_current_ma"].as_i64().unwrap() > initial)
            .await;
        viewer.drain(1.0).await;
        let later = s.state().await;
        if state_is(&later, "holding") && later["goal_current_ma"] == holding["goal_current_ma"] {
            break;
        }
        tries += 1;
        assert!(tries < 5, "the grip never settled: {later}");
    }
    let final_current = holding["goal_current_ma"].as_i64().unwrap();
    assert!(final_current <= cap);
    // 450 g at μ 0.6 needs 920 mA to stop sliding in the simulator (μ·N ≥ m·g, 8 N/A): the
    // fixed steps from 500 mA end at 1000.
    assert!((1000..=1400).contains(&final_current), "grip settled at {final_current} mA");
    assert!(holding["in_contact"].as_bool().unwrap(), "the cup is still held");
    assert!(viewer.frames > 10, "frames arrive over the stream: {}", viewer.frames);
    // The tactile path's latency from each frame's capture, as the dashboard shows it.
    let latency = s.state().await["latency"].clone();
    assert!(latency["frames"].as_u64().unwrap() > 10, "{latency}");
    let decision = latency["capture_to_decision_ms_median"].as_f64().unwrap();
    assert!(decision > 0.0 && decision < 100.0, "capture → decision within a few ticks: {latency}");
    assert!(latency["grip_changes"].as_u64().unwrap() >= 3, "the touch and two force steps at least: {latency}");
    let servo = latency["capture_to_servo_ms_median"].as_f64().unwrap();
    assert!(servo > 0.0 && servo < 100.0, "capture → servo write within a few ticks: {latency}");
    // The whole reflex, from the simulator's physical slip onset to the raised grip on the servo: a
    // pour's load surge can decide it on the frame the slide begins in (docs/evaluation.md), an
    // unsure slip waits for a second frame; never as long as half a second.
    eprintln!("slip reaction: {latency}");
    assert!(latency["slips_answered"].as_u64().unwrap() >= 1, "the pouring slip was answered: {latency}");
    let reaction = latency["slip_reaction_ms_median"].as_f64().unwrap();
    assert!(reaction > 0.0 && reaction < 500.0, "true slip onset → grip raised: {latency}");

    let (code, _) = s.press("/api/v1/grasp/release").await;
    assert_eq!(code, 200);
    viewer.until(5.0, "idle again", |t| state_is(t, "idle")).await;
    // The grasp is committed before the UI is told so: wait for that word.
    viewer.until_event(5.0, "grasp_saved").await;

    let (code, trial) = s.post("/api/v1/trials", json!({"outcome": "success", "notes": "held after pouring"})).await;
    assert_eq!(code, 201, "{trial}");
    assert_eq!(trial["grasp_id"], grasp_id, "the latest finished grasp is the one logged");
    assert_eq!(trial["object_name"], "paper cup", "object taken from the grasp");
    assert_eq!(trial["patient_code"], "P-001");
    assert_eq!(trial["end_reason"], "released");
    assert!(trial["slip_count"].as_i64().unwrap() >= 1, "{trial}");
    assert!(trial["peak_current_ma"].as_i64().unwrap() >= final_current - 20, "{trial}");
    assert!(trial["duration_ms"].as_i64().unwrap() > 1000, "{trial}");
    let (code, again) = s.post("/api/v1/trials", json!({"grasp_id": grasp_id, "outcome": "failure"})).await;
    assert_eq!(code, 409, "one trial per grasp: {again}");

    let (_, detail) = s.get(&format!("/api/v1/grasps/{grasp_id}")).await;
    // Regrip ends once per slip: "slip stopped" only when a frame says so, not between frames.
    let stopped = detail["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["message"].as_str().is_some_and(|m| m.contains("slip stopped")))
        .count();
    assert!(stopped as i64 <= trial["slip_count"].as_i64().unwrap(), "{stopped} 'slip stopped' for {trial}");
    let kinds: Vec<&str> = detail["events"].as_array().unwrap().iter().map(|e| e["kind"].as_str().unwrap()).collect();
    for k in ["touch", "slip", "force_step", "state"] {
        assert!(kinds.contains(&k), "stored event log has {k}: {kinds:?}");
    }

    let (_, mut stats) = s.get("/api/v1/stats/objects").await;
    // One success in one trial: the 95 % Wilson interval is 21–100 %.
    let low = stats[0]["ci_low"].take().as_f64().unwrap();
    assert!((low - 0.2065).abs() < 5e-4, "{low}");
    assert_eq!(
        stats,
        json!([{"object_id": cup["id"], "name": "paper cup", "category": "", "attempts": 1, "successes": 1,
                "failures": 0, "success_rate": 1.0, "ci_low": null, "ci_high": 1.0}])
    );
    let page = s.http.get(s.url("/stats")).send().await.unwrap().text().await.unwrap();
    assert!(page.contains("paper cup") && page.contains("100 %"), "stats page lists the rate");
    assert!(page.contains("21–100 %"), "and its interval");
    assert!(page.contains("/api/v1/trials.csv"), "and the CSV download");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_start_while_holding_is_refused_with_a_reason() {
    let _cores = shared().await;
    let s = common::start().await;
    s.wait_for(5.0, "a first frame", |t| !t["frame_seq"].is_null()).await;
    let (code, _) = s.press("/api/v1/grasp/start").await;
    assert_eq!(code, 200);
    let (code, body) = s.press("/api/v1/grasp/start").await;
    assert_eq!(code, 409);
    assert!(body["error"]["message"].as_str().unwrap().contains("release it first"), "{body}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_simulated_indenter_is_touched_and_held() {
    let _cores = shared().await;
    use sixthfinger::sim::gel::Indenter;
    for indenter in [Indenter::Sphere, Indenter::Cylinder, Indenter::Box, Indenter::Textured] {
        let s = common::start_with(move |c| c.sim.indenter = indenter).await;
        let (code, body) = s.press("/api/v1/grasp/start").await;
        assert_eq!(code, 200, "{body}");
        let held = s.wait_for(5.0, &format!("{indenter:?} held"), |t| state_is(t, "holding")).await;
        assert!(held["in_contact"].as_bool().unwrap(), "{indenter:?}: {held}");
        s.press("/api/v1/grasp/release").await;
        s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
        s.stop().await;
    }
}

/// A frame is perceived when it arrives, not at the next tick. With a slow 100 ms tick and a
/// frame every 130 ms, the frames fall on every phase of the tick grid in turn, so a loop that
/// only looked for frames on its tick would leave them waiting half a tick (50 ms) in the
/// median. The median, not the worst frame: one frame held up by a busy host must not fail it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_is_perceived_when_it_arrives_not_at_the_next_tick() {
    let _cores = alone().await;
    let s = common::start_with(|c| {
        c.control.tick_ms = 100;
        c.control.contact_lost_ms = 1000;
        c.control.sensor_timeout_ms = 2000;
        c.sim.fps = 1000.0 / 130.0;
    })
    .await;
    let frames = |t: &serde_json::Value| t["latency"]["frames"].as_u64().unwrap_or(0);
    let t = s.wait_for(5.0, "20 frames perceived", |t| frames(t) >= 20).await;
    let latency = &t["latency"];
    let median = latency["capture_to_decision_ms_median"].as_f64().unwrap();
    assert!(median < 20.0, "capture → decision waited for a tick: {latency}");
    // The loop still ticks on its period between frames, and once more for each frame: two
    // ticks a frame (100 ms, then 30), not a loop that spins.
    let (ticks, seq) = (t["tick"].as_f64().unwrap(), t["frame_seq"].as_f64().unwrap());
    assert!(ticks / seq < 3.0, "{ticks} ticks for {seq} frames: {}", t["tick_stats"]);
}
