//! The finger's reflex through the real sensor's costs, on the closed-loop simulator: pours into
//! the held paper cup, each frame scaled up to the GelSight Mini's 3280×2464 and encoded as its
//! MJPEG, sent over USB (24.6 MB/s) and decoded by the service's decoder, then rated, gated and
//! answered by the control loop through the MX-64 driver — against the same pours with the
//! simulator's ready 320×240 frames, in the same run, for the baseline and the `fused`
//! detectors. True slip onset → raised Goal Current written, median and p99, which frame
//! after each onset the answer was decided on, and where a frame's time goes (transfer, decode,
//! rating).
//!
//! Run: `cargo bench --bench reflex_real_path` (about ten minutes on two cores: each frame's
//! encoding takes wall time, though not simulated time). `BENCH_POURS` (default 8) and `BENCH_SEED` change the
//! run. The grip settings are the shipped defaults (300 mA, steps scaled by slip severity).
//! For scale, not measured here: the human slip reflex, 74 ± 9 ms (Johansson & Westling 1987).

#[path = "common/report.rs"]
mod report;
use report::{ms, Report};
use sixthfinger::closed_loop::{self, Options};

fn main() {
    let env = |k: &str, d: u64| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    let (pours, seed) = (env("BENCH_POURS", 8) as usize, env("BENCH_SEED", 1));
    println!("{pours} pours into the held paper cup, seed {seed}, 25 fps, 10 ms tick, 1 thread");
    let mut report = Report::new(
        "reflex_real_path",
        &format!("BENCH_POURS={pours} cargo bench --bench reflex_real_path"),
        &[
            "detector, frames",
            "slip onset → grip raised, median",
            "p99",
            "answered / unanswered",
            "slips by the frame that decided them",
            "held",
            "from capture: decision",
            "per frame (medians)",
        ],
    );
    for detector in ["baseline", "fused"] {
        for real_path in [false, true] {
            let options = Options {
                seed,
                grasps_per_object: 0,
                pours,
                detector: detector.into(),
                objects: vec!["paper cup".into()],
                real_path,
                ..Options::default()
            };
            let r = closed_loop::run(&options, |_| {}).expect("the closed loop runs");
            let path = r.real_path.as_ref().map_or("ready 320×240 frames".into(), |p| p.to_string());
            report.row(vec![
                format!("{detector}, {}", if real_path { "camera (MJPEG over USB, decoded)" } else { "simulator" }),
                ms(r.latency_ms_median),
                ms(r.latency_ms_p99),
                format!("{} / {}", r.slips_answered, r.slips_unanswered),
                r.answers_by_frames_said(),
                format!("{:.0} %", r.pouring_success_rate * 100.0),
                ms(r.capture_to_decision_ms_median),
                path,
            ]);
        }
    }
    report.write();
}
