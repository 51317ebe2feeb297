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

use sixthfinger::closed_loop::{self, Options};

fn main() {
    let env = |k: &str, d: u64| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    let (pours, seed) = (env("BENCH_POURS", 8) as usize, env("BENCH_SEED", 1));
    println!("{pours} pours into the held paper cup, seed {seed}, 25 fps, 10 ms tick, 1 thread");
    println!(
        "detector | frames | slip → grip median | p99 | answered / unanswered | slips by the frame that decided them | held | capture → decision | MJPEG | transfer | decode (p99) | rating (p99)"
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
            let path = match &r.real_path {
                Some(p) => format!(
                    "{:5.0} kB | {:5.1} ms | {:5.1} ms ({:5.1}) | {:5.1} ms ({:5.1})",
                    p.jpeg_kb_median,
                    p.transfer_ms_median,
                    p.decode_ms_median,
                    p.decode_ms_p99,
                    p.rating_ms_median,
                    p.rating_ms_p99
                ),
                None => "ready 320×240 frames".into(),
            };
            println!(
                "{detector:8} | {:9} | {:8.1} ms | {:6.1} ms | {:3} / {:3} | {:20} | {:.0} % | {:5.1} ms | {path}",
                if real_path { "camera" } else { "simulator" },
                r.latency_ms_median,
                r.latency_ms_p99,
                r.slips_answered,
                r.slips_unanswered,
                r.answers_by_frames_said(),
                r.pouring_success_rate * 100.0,
                r.capture_to_decision_ms_median
            );
        }
    }
}
