//! Per-frame cost of every touch and slip detector on real GelSight Mini frames, preprocessing
//! included: the 40 frames of the slip fixture (`tests/fixtures/gelsight/slip_set`, a box sliding
//! out, decoded by ffmpeg) streamed 10 times, each pass starting afresh as a grasp's Start does
//! (the reset itself untimed), against a plain copy of a frame in the same run.
//!
//! Run: `taskset -c 0 cargo bench --bench models` (one core, as the control thread has). The
//! control thread has 10 ms per tick and a new frame every 40 ms. `BENCH_CLIP_MODELS=a.onnx:b.onnx`
//! adds rows for candidate clip models (each with its `.json` sidecar), alone and fused. The
//! fused rows run once more with a rendered slide after the real frames, timed apart on the
//! frames its GRUs are sure of (where the clip transformer does not run) and on the others.

#[path = "common/report.rs"]
mod report;
#[path = "common/timing.rs"]
mod timing;
use report::{quantile, Report};
use timing::times_ms;

use sixthfinger::perception::baseline::{DiffTouch, MarkerFlowSlip};
use sixthfinger::perception::model::{FusedSlip, LearnedSlip, LearnedTouch, ModelError, WindowSlip, TOUCH_BLOCK};
use sixthfinger::perception::preprocess::block_mean;
use sixthfinger::perception::{SlipDetector, TouchDetector};
use sixthfinger::sensor::import::VideoFrames;
use sixthfinger::sensor::Frame;
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

const PASSES: usize = 10;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let frames = decode(&root.join("tests/fixtures/gelsight/slip_set/blue_box/g02/camera_2.avi"));
    let models = root.join("models");
    let n = frames.len() * PASSES;
    println!("{} real 320×240 frames × {PASSES} passes, per frame, one thread", frames.len());
    let mut report = Report::new(
        "models",
        "taskset -c 0 cargo bench --bench models",
        &["per frame, one core", "median", "p99", "against a frame copy"],
    );

    let mut out = vec![0u8; frames[0].rgb.len()];
    let mut i = 0;
    let copy = times_ms(n, || {
        out.copy_from_slice(black_box(&frames[i % frames.len()].rgb));
        i += 1;
    });
    let copy_median = copy[copy.len() / 2];
    row(&mut report, "baseline: copying one frame", &copy, copy_median);

    let mut means = vec![0f32; 3 * (240 / TOUCH_BLOCK) * (320 / TOUCH_BLOCK)];
    let mut i = 0;
    let pre = times_ms(n, || {
        block_mean(black_box(&frames[i % frames.len()]), TOUCH_BLOCK, &mut means).unwrap();
        i += 1;
    });
    row(&mut report, "5×5 block means (the models' input)", &pre, copy_median);

    let mut diff = DiffTouch::new();
    row(
        &mut report,
        "touch diff-baseline",
        &stream(&frames, &mut diff, |d, f| d.set_reference(f), |d, f| d.touch_probability(f)),
        copy_median,
    );
    match LearnedTouch::load(&models.join("touch.onnx")) {
        Ok(mut cnn) => row(
            &mut report,
            "touch touch-cnn (block means + CNN)",
            &stream(&frames, &mut cnn, |d, f| d.set_reference(f), |d, f| d.touch_probability(f)),
            copy_median,
        ),
        Err(e) => skipped(&mut report, "touch-cnn", e),
    }
    let mut flow = MarkerFlowSlip::new();
    row(
        &mut report,
        "slip marker-flow-baseline",
        &stream(&frames, &mut flow, |d, _| d.reset(), |d, f| d.slip_probability(f)),
        copy_median,
    );
    match LearnedSlip::load(&models.join("slip.onnx")) {
        Ok(mut gru) => row(
            &mut report,
            "slip slip-gru (features + GRU step)",
            &stream(&frames, &mut gru, |d, _| d.reset(), |d, f| d.slip_probability(f)),
            copy_median,
        ),
        Err(e) => skipped(&mut report, "slip-gru", e),
    }
    match WindowSlip::load(&models.join("slip_timesformer.onnx")) {
        Ok(mut clip) => {
            let s = clip.spec();
            let label = format!("slip slip-timesformer ({}×{} clip, block {})", s.frames, s.stride, s.block);
            row(
                &mut report,
                &label,
                &stream(&frames, &mut clip, |d, _| d.reset(), |d, f| d.slip_probability(f)),
                copy_median,
            )
        }
        Err(e) => skipped(&mut report, "slip-timesformer", e),
    }
    fused(&mut report, &frames, &models.join("slip.onnx"), &models.join("slip_timesformer.onnx"), "", copy_median);
    // Candidate clip models (not shipped), to price an export before it replaces the shipped one.
    for path in std::env::var("BENCH_CLIP_MODELS").unwrap_or_default().split(':').filter(|p| !p.is_empty()) {
        let path = Path::new(path);
        match WindowSlip::load(path) {
            Ok(mut clip) => {
                let label = format!("slip candidate {}", path.display());
                row(
                    &mut report,
                    &label,
                    &stream(&frames, &mut clip, |d, _| d.reset(), |d, f| d.slip_probability(f)),
                    copy_median,
                )
            }
            Err(e) => skipped(&mut report, "candidate", e),
        }
        fused(&mut report, &frames, &models.join("slip.onnx"), path, &format!(" with {}", path.display()), copy_median);
    }
    report.write();
}

/// The fused detector of the GRU `gru` and the clip model `clip`.
fn fused(report: &mut Report, frames: &[Frame], gru: &Path, clip: &Path, which: &str, copy_median: f64) {
    match LearnedSlip::load(gru).and_then(|gru| Ok(FusedSlip::new(gru, WindowSlip::load(clip)?))) {
        Ok(mut fused) => {
            row(
                report,
                &format!("slip slip-fused (GRU and clip model, mean){which}"),
                &stream(frames, &mut fused, |d, _| d.reset(), |d, f| d.slip_probability(f)),
                copy_median,
            );
            // On a frame its GRUs are sure of, fused does not run its clip transformer: the
            // real clip has none, the rendered slide some.
            let (sure, unsure) = by_sureness(&[frames, &sixthfinger::sim::gel::rendered_slide()], &mut fused);
            for (which_frames, ms) in [("sure", sure), ("not sure", unsure)] {
                match ms.len() / PASSES {
                    0 => println!("  + a rendered slide: no frame {which_frames}{which}"),
                    n => row(report, &format!("  + a rendered slide: {n} {which_frames}{which}"), &ms, copy_median),
                }
            }
        }
        Err(e) => skipped(report, "slip-fused", e),
    }
}

/// The fixture video's frames.
fn decode(video: &Path) -> Vec<Frame> {
    let mut v = VideoFrames::open(video).expect("the fixture video opens (is ffmpeg installed?)");
    v.read_frames(usize::MAX).expect("the fixture video decodes")
}

/// Per-frame times (ms, sorted) of [`PASSES`] passes over `frames`: `start` on the first frame
/// of each pass (untimed), then `rate` on every frame (timed).
fn stream<D>(
    frames: &[Frame],
    detector: &mut D,
    start: impl Fn(&mut D, &Frame),
    rate: impl Fn(&mut D, &Frame) -> f32,
) -> Vec<f64> {
    let mut ms = Vec::with_capacity(frames.len() * PASSES);
    for _ in 0..PASSES {
        start(detector, &frames[0]);
        for f in frames {
            let t = Instant::now();
            black_box(rate(detector, black_box(f)));
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    ms.sort_by(f64::total_cmp);
    ms
}

/// Per-frame times (ms, sorted) of `detector` over [`PASSES`] passes of the `clips`, each started
/// afresh, apart for the frames it was sure of and the others.
fn by_sureness(clips: &[&[Frame]], detector: &mut dyn SlipDetector) -> (Vec<f64>, Vec<f64>) {
    let (mut sure, mut unsure) = (Vec::new(), Vec::new());
    for _ in 0..PASSES {
        for clip in clips {
            detector.reset();
            for f in clip.iter() {
                let t = Instant::now();
                let p = detector.slip_probability(black_box(f));
                let ms = t.elapsed().as_secs_f64() * 1e3;
                if detector.is_sure(p) { &mut sure } else { &mut unsure }.push(ms);
            }
        }
    }
    for v in [&mut sure, &mut unsure] {
        v.sort_by(f64::total_cmp);
    }
    (sure, unsure)
}

fn row(report: &mut Report, name: &str, sorted_ms: &[f64], copy_median: f64) {
    report.timing(name, sorted_ms, &[format!("{:.0}×", quantile(sorted_ms, 0.5) / copy_median)]);
}

fn skipped(report: &mut Report, name: &str, e: ModelError) {
    report.row(vec![name.to_string(), "skipped".into(), "—".into(), e.to_string()]);
}
