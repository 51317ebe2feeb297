//! The closed-loop evaluation at full size (`sixthfinger eval closed-loop`, docs/evaluation.md):
//! the paper's experiment with the shipped defaults and the baseline detectors (30 grasps of each
//! of the 14 objects and 30 pours, one thread, so the latencies are a lone control loop's), then
//! 10 000 fault-injected grasps on two threads, each checked against its fault's safe state.
//!
//! Run: `cargo bench --bench closed_loop` (about 15 minutes on the 2-core development machine).
//! `BENCH_FAULT_GRASPS=N` changes the number of fault-injected grasps, `BENCH_SEED` the seed.

#[path = "common/report.rs"]
mod report;
use report::{ms, Report};
use sixthfinger::closed_loop::{self, faults, Options};
use std::time::Instant;

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    let seed = env("BENCH_SEED", 1);
    let options = Options { seed, ..Options::default() };
    let t = Instant::now();
    let r = closed_loop::run(&options, |_| {}).expect("the experiment runs");
    let command = match (std::env::var("BENCH_SEED"), std::env::var("BENCH_FAULT_GRASPS")) {
        (Err(_), Err(_)) => "cargo bench --bench closed_loop".to_string(),
        _ => format!(
            "BENCH_SEED={seed} BENCH_FAULT_GRASPS={} cargo bench --bench closed_loop",
            env("BENCH_FAULT_GRASPS", 10_000)
        ),
    };
    let mut report = Report::new("closed_loop", &command, &["closed loop", "result"]);
    let mut kv = |k: &str, v: String| report.row(vec![k.to_string(), v]);
    kv(
        "experiment",
        format!(
            "seed {seed}, {} grasps, {} pours, detector {}, policy {}, initial {} mA; {:.0} s, {:.0}× real time",
            r.grasps,
            r.pours,
            r.detector,
            r.force_policy,
            r.initial_current_ma,
            t.elapsed().as_secs_f64(),
            r.speed_vs_real_time
        ),
    );
    kv(
        "held",
        format!(
            "grasps {:.1} %, pours {:.1} %; crushes {}, cap violations {}",
            r.grasp_success_rate * 100.0,
            r.pouring_success_rate * 100.0,
            r.crushes,
            r.cap_violations
        ),
    );
    kv(
        "physical slip onset → raised grip written",
        format!(
            "median {}, p99 {} ({} answered, {} unanswered)",
            ms(r.latency_ms_median),
            ms(r.latency_ms_p99),
            r.slips_answered,
            r.slips_unanswered
        ),
    );
    kv("slips by the frame that decided them", r.answers_by_frames_said());
    kv(
        "grip and time (medians)",
        format!(
            "peak grip {:.2}× the least that holds; grasp {:.2} s",
            r.peak_grip_ratio_median, r.grasp_time_s_median
        ),
    );
    let n = env("BENCH_FAULT_GRASPS", 10_000) as usize;
    let t = Instant::now();
    let f = faults::run(&Options { threads: 2, ..options }, n, |_| {}).expect("the fault runs run");
    kv(
        "fault-injected grasps (2 threads)",
        format!(
            "{} grasps, {} in the expected safe state ({:.2} %), {} cap violations; {:.0} s",
            f.fault_grasps,
            f.as_expected,
            f.safe_state_rate * 100.0,
            f.cap_violations,
            t.elapsed().as_secs_f64()
        ),
    );
    let per_fault: Vec<String> =
        f.per_fault.iter().map(|p| format!("{} {:?} {}/{}", p.fault, p.expected, p.as_expected, p.grasps)).collect();
    kv("per fault (expected safe state, as expected / grasps)", per_fault.join("; "));
    for g in &f.failures {
        println!("  not as expected: {} at {:.2} s ({}, {}): {:?}", g.fault, g.at_s, g.object, g.state, g.failure);
    }
    report.write();
    assert_eq!(r.cap_violations + f.cap_violations, 0, "a goal current over the cap");
}
