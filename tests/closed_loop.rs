//! The closed-loop evaluation (`sixthfinger eval closed-loop`) in short runs: the real control
//! loop, driver and detectors on the simulator, on a virtual clock. The full runs (30 grasps
//! per object, 10 000 fault-injected grasps) are in docs/evaluation.md with their commands.

use sixthfinger::closed_loop::{self, faults, Options};
use sixthfinger::domain::settings::GraspSettings;
use sixthfinger::units::Milliamps;
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

/// The rig charges the loop thread's CPU time to the virtual clock, so runs side by side on two
/// cores slow each other's simulated computer (shared caches and memory). The real-path run, the
/// heaviest, faulted under a loaded CI machine; it runs alone, the others side by side.
static CORES: RwLock<()> = RwLock::new(());

fn shared() -> RwLockReadGuard<'static, ()> {
    CORES.read().unwrap_or_else(|e| e.into_inner())
}

fn alone() -> RwLockWriteGuard<'static, ()> {
    CORES.write().unwrap_or_else(|e| e.into_inner())
}

/// Short runs on two threads. The debug build's loop thread was seen to spend over 100 ms of
/// CPU time between two servo packets on a loaded CI host, which fired the servo's watchdog in a
/// grasp; these runs check the grasps, so their watchdog allows a second (the watchdog itself is
/// tested in `host_death.rs`, and the release build's full runs keep the configured 100 ms).
fn options(grasps: usize, pours: usize) -> Options {
    let bus_watchdog =
        if cfg!(debug_assertions) { std::time::Duration::from_secs(1) } else { Options::default().bus_watchdog };
    Options { grasps_per_object: grasps, pours, threads: 2, bus_watchdog, ..Options::default() }
}

#[test]
fn a_short_experiment_holds_every_object_and_pour_without_crushing_or_passing_the_cap() {
    let _cores = shared();
    let r = closed_loop::run(&options(2, 3), |_| {}).unwrap();
    assert_eq!((r.grasps, r.pours), (28, 3));
    assert_eq!(r.per_object.len(), 14, "the paper's nine and five more");
    assert!(r.per_object.iter().all(|o| o.grasps == 2));
    assert_eq!(r.grasp_success_rate, 1.0, "{:#?}", r.failures);
    assert_eq!(r.pouring_success_rate, 1.0, "{:#?}", r.failures);
    assert_eq!((r.crushes, r.cap_violations), (0, 0));
    assert!(r.slips_answered > 0, "the lift and the pours make the objects slip, and the grip answers");
    assert!(r.latency_ms_median > 0.0 && r.latency_ms_p99 >= r.latency_ms_median);
    assert!(r.peak_grip_ratio_median > 1.0, "a grip that held is at least the least that holds");
    assert!(r.grasp_time_s_median > 0.3 && r.grasp_time_s_median < 20.0, "{}", r.grasp_time_s_median);
    assert!(r.speed_vs_real_time > 1.0, "faster than real time: {:.1}×", r.speed_vs_real_time);
    // The keys other tools read.
    let json = serde_json::to_value(&r).unwrap();
    for key in [
        "grasps",
        "grasp_success_rate",
        "pours",
        "pouring_success_rate",
        "latency_ms_median",
        "latency_ms_p99",
        "peak_grip_ratio_median",
        "crushes",
        "cap_violations",
        "grasp_time_s_median",
        "per_object",
        "detector",
    ] {
        assert!(json.get(key).is_some(), "no {key} in the report");
    }
    let first = &json["per_object"][0];
    assert!(first["object"].is_string() && first["grasps"].is_u64() && first["successes"].is_u64());
}

#[test]
fn a_grip_that_starts_too_hard_is_counted_as_crushing_the_bread() {
    let _cores = shared();
    let settings = GraspSettings { initial_current_ma: Milliamps(500), ..GraspSettings::default() };
    let o = Options { settings, objects: vec!["bread roll".into()], pours: 0, ..options(2, 0) };
    let r = closed_loop::run(&o, |_| {}).unwrap();
    assert_eq!(r.crushes, 2, "4 N on a roll that dents at 3 N: {:#?}", r.outcomes);
    assert_eq!(r.grasp_success_rate, 0.0);
    assert!(r.failures[0].failure.as_deref().unwrap().contains("crushed"));
}

#[test]
fn on_a_pure_clock_the_same_seed_gives_the_same_run() {
    let _cores = shared();
    let o = Options {
        deterministic: true,
        objects: vec!["ceramic mug".into(), "paper cup".into()],
        seed: 7,
        ..options(2, 1)
    };
    let strip = |mut r: closed_loop::Report| {
        r.speed_vs_real_time = 0.0;
        serde_json::to_string(&r).unwrap()
    };
    let (a, b) = (closed_loop::run(&o, |_| {}).unwrap(), closed_loop::run(&o, |_| {}).unwrap());
    assert!(a.slips_answered > 0);
    assert_eq!(strip(a), strip(b));
    let other = closed_loop::run(&Options { seed: 8, ..o }, |_| {}).unwrap();
    assert_ne!(other.outcomes[0].grasp_time_s, None);
}

/// On a pure clock the answer to a slip depends only on the frames, the gate and the loop: the
/// baseline decides most slips on their first frame, so half of them are answered within 50 ms,
/// and none waits for more than three frames; the frame each answer was decided on agrees with
/// its latency.
#[test]
fn slips_are_answered_within_a_frame_or_two_of_their_onset() {
    let _cores = shared();
    let o = Options {
        deterministic: true,
        objects: vec!["drink can".into(), "ceramic mug".into(), "paper cup".into()],
        ..options(4, 3)
    };
    let r = closed_loop::run(&o, |_| {}).unwrap();
    assert!(r.slips_answered >= 5 && r.slips_unanswered == 0, "{} / {}", r.slips_answered, r.slips_unanswered);
    assert!(r.latency_ms_median <= 50.0, "median {} ms", r.latency_ms_median);
    let slowest = r.outcomes.iter().flat_map(|o| o.latencies_ms.iter().copied()).fold(0.0, f64::max);
    assert!(slowest <= 130.0, "slowest {slowest} ms");
    // With no time for the work, a slip answered after k frames was answered on the k-th: the
    // onset came within the period before the first, and the write (the bus's few ms) after it.
    for o in &r.outcomes {
        assert_eq!(o.frames_to_answer.len(), o.latencies_ms.len());
        for (&k, &ms) in o.frames_to_answer.iter().zip(&o.latencies_ms) {
            assert!(k >= 1 && (k - 1) as f64 * 40.0 < ms && ms <= k as f64 * 40.0 + 5.0, "{ms} ms after {k} frames");
        }
    }
    assert_eq!(r.answers_by_frames.iter().sum::<usize>(), r.slips_answered);
    assert!(r.answers_by_frames[1] * 2 > r.slips_answered, "most on their first frame: {:?}", r.answers_by_frames);
}

#[test]
fn every_injected_fault_ends_in_its_documented_safe_state() {
    let _cores = shared();
    let n = std::env::var("SIXTHFINGER_FAULT_GRASPS").ok().and_then(|v| v.parse().ok()).unwrap_or(160);
    let r = faults::run(&options(0, 0), n, |_| {}).unwrap();
    assert_eq!(r.fault_grasps, n);
    assert_eq!(r.cap_violations, 0);
    assert!(r.per_fault.iter().all(|f| f.grasps >= n / faults::FAULTS.len()), "{:?}", r.per_fault);
    assert_eq!(r.as_expected, n, "{:#?}", r.failures);
}

#[test]
fn an_unknown_object_is_named_with_the_ones_there_are() {
    let _cores = shared();
    let o = Options { objects: vec!["anvil".into()], ..options(1, 0) };
    let e = closed_loop::run(&o, |_| {}).unwrap_err().to_string();
    assert!(e.contains("anvil") && e.contains("tomato"), "{e}");
}

#[test]
fn a_grasp_on_the_real_sensor_path_holds_and_says_where_the_time_went() {
    let _cores = alone();
    let o = Options { objects: vec!["drink can".into()], real_path: true, ..options(1, 0) };
    let r = closed_loop::run(&o, |_| {}).unwrap();
    assert_eq!(r.grasp_success_rate, 1.0, "{:#?}", r.failures);
    let json = serde_json::to_value(&r).unwrap();
    assert!(json["real_path"]["decode_ms_median"].is_number(), "{}", json["real_path"]);
    let p = r.real_path.expect("a real-path run reports its path");
    assert!(p.frames > 25, "every frame took the path: {}", p.frames);
    assert!((100.0..2000.0).contains(&p.jpeg_kb_median), "{} kB", p.jpeg_kb_median);
    let wire_ms = p.jpeg_kb_median * 1024.0 / sixthfinger::sim::tactile::USB_BYTES_PER_S * 1e3;
    assert!((p.transfer_ms_median - wire_ms).abs() < 1.0, "{} ms for {} kB", p.transfer_ms_median, p.jpeg_kb_median);
    assert!(p.decode_ms_median > 0.0 && p.decode_ms_p99 >= p.decode_ms_median);
    assert!(p.rating_ms_median > 0.0);
    // Without it, no such key.
    let plain = serde_json::to_value(closed_loop::run(&options(1, 0), |_| {}).unwrap()).unwrap();
    assert!(plain.get("real_path").is_none());
}

#[test]
fn a_recorded_run_is_a_dataset_that_eval_slip_scores_by_its_truth() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("grasps");
    let o = Options {
        objects: vec!["drink can".into(), "bread roll".into()],
        deterministic: true,
        record: Some(root.clone()),
        ..options(1, 0)
    };
    let r = closed_loop::run(&o, |_| {}).unwrap();
    let labels = std::fs::read_to_string(root.join("grasps.csv")).unwrap();
    let rows: Vec<&str> = labels.lines().collect();
    assert_eq!(rows[0], "object,grasp,label,camera_0");
    // The heavy can slips as it is lifted at the initial grip; the light roll does not.
    assert_eq!(r.outcomes.iter().map(|g| !g.latencies_ms.is_empty()).collect::<Vec<_>>(), [true, false]);
    assert_eq!(
        rows[1..],
        [
            "sim_drink_can,s1-g001,slip,sim_drink_can/s1-g001.avi",
            "sim_bread_roll,s1-g001,stable,sim_bread_roll/s1-g001.avi"
        ]
    );
    let models = sixthfinger::eval::default_models_dir();
    let scored = sixthfinger::eval::eval_slip(&root, "baseline", &models, |_| {}).unwrap();
    assert_eq!((scored.slip_videos, scored.stable_videos), (1, 1));
    assert_eq!(scored.slip_recall, 1.0, "the baseline answered the can's slip in the run, so it finds it again");
    let again = closed_loop::run(&o, |_| {}).unwrap_err().to_string();
    assert!(again.contains("not empty"), "a second run does not mix into the first's recordings: {again}");
}
