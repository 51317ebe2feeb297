//! Control-loop timing under load: tick period median/p99 and frames per second per viewer with
//! 0, 1 and 10 WebSocket viewers watching the live stream at 25 fps, with the baseline detectors
//! and with the learned `fused` pair (rated on the rating thread, so the tick should not feel
//! the model), in the same run.
//!
//! Then `fused` with 10 viewers and two threads beside the service that never sleep (a training
//! job, another program: both cores always busy), with the control and button threads' short
//! time slice (`os::wakeup`) and without it, in turn, twice.
//!
//! Run: `cargo bench --bench stream` (release build). Each configuration runs for 10 s, the
//! length of the control thread's statistics window, after 1 s of warm-up.

use futures_util::StreamExt;
use sixthfinger::perception::{DetectorChoice, DetectorSet};
#[path = "../tests/common/mod.rs"]
mod common;
#[path = "common/report.rs"]
mod report;
use report::{ms, Report};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;

const WINDOW: Duration = Duration::from_secs(10);

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let mut report = Report::new(
        "stream",
        "cargo bench --bench stream",
        &[
            "detectors, load, time slice",
            "viewers",
            "tick period median",
            "p99",
            "busy median / p99",
            "overruns",
            "fps per viewer (min / median)",
            "rating median / p99",
            "frames skipped",
        ],
    );
    for detector in [DetectorSet::Baseline, DetectorSet::Fused] {
        run(&mut report, detector, &[0, 1, 10], false, true).await;
    }
    let hogs = Hogs::start(2);
    for short_slice in [true, false, true, false] {
        run(&mut report, DetectorSet::Fused, &[10], true, short_slice).await;
    }
    drop(hogs);
    report.write();
}

/// Threads that spin until dropped.
struct Hogs {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Hogs {
    fn start(n: usize) -> Hogs {
        let stop = Arc::new(AtomicBool::new(false));
        let threads = (0..n)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 1.0f64;
                    while !stop.load(Ordering::Relaxed) {
                        for _ in 0..1000 {
                            x = std::hint::black_box(x * 1.000_000_1 + 1e-9);
                        }
                    }
                })
            })
            .collect();
        Hogs { stop, threads }
    }
}

impl Drop for Hogs {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

async fn run(report: &mut Report, detector: DetectorSet, viewer_counts: &[usize], busy_cores: bool, short_slice: bool) {
    let server = common::start_with(|c| {
        c.perception.detector = DetectorChoice::Fixed(detector);
        c.control.short_time_slice = short_slice;
        // Every viewer of the bench is the harness's token: one caller may hold them all here.
        c.stream.max_viewers_per_caller = c.stream.max_viewers;
    })
    .await;
    // Hold an object, so perception works on contact frames as in use.
    server.press("/api/v1/grasp/start").await;

    let busy = if busy_cores { ", both cores busy beside it" } else { "" };
    let slice = if short_slice { "short slice" } else { "default slice" };
    let config = format!("{}{busy}, {slice}", detector.name());
    for &viewers in viewer_counts {
        let frames: Vec<Arc<AtomicUsize>> = (0..viewers).map(|_| Arc::new(AtomicUsize::new(0))).collect();
        let mut tasks = Vec::new();
        for counter in &frames {
            let (mut ws, _) = tokio_tungstenite::connect_async(server.stream_request("?fps=25")).await.unwrap();
            let counter = counter.clone();
            tasks.push(tokio::spawn(async move {
                while let Some(Ok(msg)) = ws.next().await {
                    if matches!(msg, Message::Binary(_)) {
                        counter.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }));
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        let before: Vec<usize> = frames.iter().map(|c| c.load(Ordering::Relaxed)).collect();
        let before_state = server.state().await;
        let overruns_before = before_state["tick_stats"]["overruns"].as_u64().unwrap();
        let dropped_before = before_state["latency"]["frames_dropped"].as_u64().unwrap();
        tokio::time::sleep(WINDOW).await;
        let t = server.state().await;
        let mut fps: Vec<f64> = frames
            .iter()
            .zip(before)
            .map(|(c, b)| (c.load(Ordering::Relaxed) - b) as f64 / WINDOW.as_secs_f64())
            .collect();
        fps.sort_by(f64::total_cmp);
        let ts = &t["tick_stats"];
        let fps_text =
            if fps.is_empty() { "—".to_string() } else { format!("{:.1} / {:.1}", fps[0], fps[fps.len() / 2]) };
        let f = |v: &serde_json::Value| v.as_f64().unwrap();
        report.row(vec![
            config.clone(),
            viewers.to_string(),
            ms(f(&ts["period_ms_median"])),
            ms(f(&ts["period_ms_p99"])),
            format!("{} / {}", ms(f(&ts["busy_ms_median"])), ms(f(&ts["busy_ms_p99"]))),
            (ts["overruns"].as_u64().unwrap() - overruns_before).to_string(),
            fps_text,
            format!("{} / {}", ms(f(&t["latency"]["perception_ms_median"])), ms(f(&t["latency"]["perception_ms_p99"]))),
            (t["latency"]["frames_dropped"].as_u64().unwrap() - dropped_before).to_string(),
        ]);
        for task in tasks {
            task.abort();
        }
    }
    server.stop().await;
}
