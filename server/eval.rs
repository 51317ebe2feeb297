//! `sixthfinger eval slip|touch`: the live detectors over labelled datasets, frame by frame, as
//! the control thread runs them. Other tools call this; its JSON keys are an interface.
//!
//! Slip: every camera video of `grasps.csv` is streamed at its frame rate through [`Perception`]
//! with the reference taken from its first frame (as the controller takes it at Start). A slip
//! event counts once the contact has lasted the controller's settle time (the controller watches
//! for slip only from Holding on). A video is predicted `slip` if such an event fires; a grasp is
//! `slip` if any of its cameras fired. Nothing looks ahead: a decision at frame k depends only on
//! frames 0..=k (`tests/eval.rs` checks it), and the clip length is never used.

use crate::control::settings::GraspSettings;
use crate::perception::Perception;
use crate::sensor::import::{read_labels, ImportError, VideoFrames};
use crate::sensor::{Frame, FRAME_HEIGHT, FRAME_WIDTH};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Import(#[from] ImportError),
    #[error("{0}: {1}")]
    File(PathBuf, String),
    #[error("unknown detector \"{0}\": available are {1}")]
    Detector(String, String),
    #[error("{0}")]
    Dataset(String),
}

/// The detectors `--detector` can name: the non-learned baselines, or the touch baseline with
/// the learned slip model of `models/slip.onnx`.
pub const DETECTORS: &[&str] = &["baseline", "model"];

/// The shipped slip model.
pub fn slip_model_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/slip.onnx")
}

/// The perception stack `name` stands for.
pub fn perception(name: &str) -> Result<Perception, EvalError> {
    use crate::perception::{baseline::DiffTouch, model::LearnedSlip};
    match name {
        "baseline" => Ok(Perception::baseline()),
        "model" => {
            let slip = LearnedSlip::load(&slip_model_path()).map_err(|e| EvalError::Dataset(e.to_string()))?;
            Ok(Perception::new(Box::new(DiffTouch::new()), Box::new(slip)))
        }
        other => Err(EvalError::Detector(other.into(), DETECTORS.join(", "))),
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct VideoResult {
    pub object: String,
    pub grasp: String,
    pub camera: String,
    pub label: String,
    pub predicted: String,
    pub first_alarm_frame: Option<u64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct SlipReport {
    pub videos: usize,
    pub slip_videos: usize,
    pub stable_videos: usize,
    pub balanced_accuracy: f64,
    pub slip_recall: f64,
    pub false_alarm_rate: f64,
    pub grasp_balanced_accuracy: f64,
    pub ms_per_frame_median: f64,
    pub ms_per_frame_p99: f64,
    pub detector: String,
    pub results: Vec<VideoResult>,
}

/// What the live detector decides over one video, frame by frame.
pub struct Decisions {
    /// The first frame at which a slip event fired (counting from 0).
    pub first_alarm_frame: Option<u64>,
    /// Per frame: in contact, slipping (debounced), slip event.
    pub per_frame: Vec<(bool, bool, bool)>,
    pub frame_ms: Vec<f64>,
}

/// Runs `perception` over frames as they arrive, with the controller's thresholds and settle time.
pub struct StreamingSlip {
    perception: Perception,
    touch_threshold: f32,
    slip_threshold: f32,
    settle_frames: u64,
    contact_frames: u64,
    started: bool,
}

impl StreamingSlip {
    pub fn new(perception: Perception, settings: &GraspSettings, settle: Duration, fps: f64) -> StreamingSlip {
        StreamingSlip {
            perception,
            touch_threshold: settings.touch_threshold,
            slip_threshold: settings.slip_threshold,
            settle_frames: (settle.as_secs_f64() * fps).ceil() as u64,
            contact_frames: 0,
            started: false,
        }
    }

    /// One frame; returns (in contact, slipping, slip event that counts).
    pub fn push(&mut self, frame: &Frame) -> (bool, bool, bool) {
        if !self.started {
            self.perception.reset(frame);
            self.started = true;
        }
        let p = self.perception.process(frame, self.touch_threshold, self.slip_threshold);
        self.contact_frames = if p.in_contact { self.contact_frames + 1 } else { 0 };
        let counts = p.slip_onset && self.contact_frames > self.settle_frames;
        (p.in_contact, p.slipping, counts)
    }
}

/// Streams one video through a fresh detector.
pub fn run_video(
    video: &Path,
    detector: &str,
    settings: &GraspSettings,
    settle: Duration,
) -> Result<Decisions, EvalError> {
    let mut frames = VideoFrames::open(video)?;
    let fps = frames.probe().fps;
    let mut slip = StreamingSlip::new(perception(detector)?, settings, settle, fps);
    let t0 = Instant::now();
    let mut frame = Frame {
        seq: 0,
        captured: t0,
        width: FRAME_WIDTH,
        height: FRAME_HEIGHT,
        rgb: vec![0; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize],
        truth: None,
    };
    let mut d = Decisions { first_alarm_frame: None, per_frame: Vec::new(), frame_ms: Vec::new() };
    while frames.next_into(&mut frame.rgb)? {
        frame.captured = t0 + Duration::from_secs_f64(frame.seq as f64 / fps);
        let t = Instant::now();
        let decision = slip.push(&frame);
        d.frame_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if decision.2 && d.first_alarm_frame.is_none() {
            d.first_alarm_frame = Some(frame.seq);
        }
        d.per_frame.push(decision);
        frame.seq += 1;
    }
    frames.finish()?;
    Ok(d)
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// `eval slip` over a dataset folder.
pub fn eval_slip(
    dataset: &Path,
    detector: &str,
    mut progress: impl FnMut(&VideoResult),
) -> Result<SlipReport, EvalError> {
    perception(detector)?;
    let rows = read_labels(&dataset.join("grasps.csv"))?;
    let settings = GraspSettings::default();
    let settle = Duration::from_millis(crate::config::ControlConfig::default().settle_ms as u64);
    let mut results = Vec::new();
    let mut ms = Vec::new();
    let mut grasps: Vec<(bool, bool)> = Vec::new(); // (label slip, predicted slip)
    for row in &rows {
        let label_slip = match row.label.as_str() {
            "slip" => true,
            "stable" => false,
            other => {
                return Err(EvalError::Dataset(format!(
                    "{}: grasp {}/{} has label \"{other}\"; expected slip or stable",
                    dataset.join("grasps.csv").display(),
                    row.object,
                    row.grasp
                )))
            }
        };
        let mut any = false;
        for (camera, file) in &row.videos {
            let d = run_video(&dataset.join(file), detector, &settings, settle)?;
            ms.extend(d.frame_ms.iter().copied());
            let fired = d.first_alarm_frame.is_some();
            any |= fired;
            let r = VideoResult {
                object: row.object.clone(),
                grasp: row.grasp.clone(),
                camera: camera.clone(),
                label: row.label.clone(),
                predicted: if fired { "slip" } else { "stable" }.into(),
                first_alarm_frame: d.first_alarm_frame,
            };
            progress(&r);
            results.push(r);
        }
        grasps.push((label_slip, any));
    }
    let count =
        |label: &str, predicted: &str| results.iter().filter(|r| r.label == label && r.predicted == predicted).count();
    let (slip_videos, stable_videos) =
        (results.iter().filter(|r| r.label == "slip").count(), results.iter().filter(|r| r.label == "stable").count());
    let slip_recall = ratio(count("slip", "slip"), slip_videos);
    let false_alarm_rate = ratio(count("stable", "slip"), stable_videos);
    let g_slip = grasps.iter().filter(|g| g.0).count();
    let g_stable = grasps.len() - g_slip;
    let g_recall = ratio(grasps.iter().filter(|g| g.0 && g.1).count(), g_slip);
    let g_specificity = ratio(grasps.iter().filter(|g| !g.0 && !g.1).count(), g_stable);
    ms.sort_by(f64::total_cmp);
    Ok(SlipReport {
        videos: results.len(),
        slip_videos,
        stable_videos,
        balanced_accuracy: (slip_recall + 1.0 - false_alarm_rate) / 2.0,
        slip_recall,
        false_alarm_rate,
        grasp_balanced_accuracy: (g_recall + g_specificity) / 2.0,
        ms_per_frame_median: percentile(&ms, 0.5),
        ms_per_frame_p99: percentile(&ms, 0.99),
        detector: detector.into(),
        results,
    })
}

#[derive(Clone, Debug, Serialize)]
pub struct TouchReport {
    pub images: usize,
    pub accuracy: f64,
    pub precision: f64,
    pub recall: f64,
    pub ms_per_frame_median: f64,
    pub detector: String,
}

/// Loads an image of any size as a 320×240 working frame (resized; no crop).
pub fn load_frame(path: &Path) -> Result<Frame, EvalError> {
    let img = image::open(path).map_err(|e| EvalError::File(path.into(), format!("not a readable image: {e}")))?;
    let rgb = img.to_rgb8();
    let rgb = if rgb.dimensions() == (FRAME_WIDTH, FRAME_HEIGHT) {
        rgb
    } else {
        image::imageops::resize(&rgb, FRAME_WIDTH, FRAME_HEIGHT, image::imageops::FilterType::Triangle)
    };
    Ok(Frame {
        seq: 0,
        captured: Instant::now(),
        width: FRAME_WIDTH,
        height: FRAME_HEIGHT,
        rgb: rgb.into_raw(),
        truth: None,
    })
}

/// `eval touch` over a folder with `touch.csv` (`image,label`, label `contact` or `none`).
///
/// A single image carries no reference of its own, and the baseline compares with the untouched
/// gel: `touch.csv` then needs a `reference` column naming an untouched image of the same sensor.
/// The label of an image is read only to score the decision, never before it.
pub fn eval_touch(dataset: &Path, detector: &str) -> Result<TouchReport, EvalError> {
    let csv_path = dataset.join("touch.csv");
    let bad = |why: String| EvalError::File(csv_path.clone(), why);
    let text = std::fs::read_to_string(&csv_path).map_err(|e| bad(e.to_string()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().ok_or_else(|| bad("empty file".into()))?.split(',').map(str::trim).collect();
    let col = |n: &str| header.iter().position(|h| *h == n);
    let (Some(ci), Some(cl)) = (col("image"), col("label")) else {
        return Err(bad("needs the columns image,label".into()));
    };
    let cr = col("reference");
    let mut perception = perception(detector)?;
    let settings = GraspSettings::default();
    let (mut tp, mut fp, mut tn, mut fne) = (0usize, 0usize, 0usize, 0usize);
    let mut ms = Vec::new();
    let mut current_reference: Option<String> = None;
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != header.len() {
            return Err(bad(format!("line {}: {} fields, the header has {}", n + 2, f.len(), header.len())));
        }
        let truth = match f[cl] {
            "contact" => true,
            "none" => false,
            other => return Err(bad(format!("line {}: label \"{other}\"; expected contact or none", n + 2))),
        };
        let frame = load_frame(&dataset.join(f[ci]))?;
        let reference = cr.map(|c| f[c].to_string()).filter(|r| !r.is_empty());
        let Some(reference) = reference else {
            return Err(bad(format!(
                "line {}: the {detector} touch detector compares with the untouched gel: add a `reference` column naming an untouched image of the same sensor",
                n + 2
            )));
        };
        if current_reference.as_deref() != Some(reference.as_str()) {
            perception.reset(&load_frame(&dataset.join(&reference))?);
            current_reference = Some(reference);
        }
        let t = Instant::now();
        let touch = perception.touch_probability(&frame);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        match (touch >= settings.touch_threshold, truth) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, false) => tn += 1,
            (false, true) => fne += 1,
        }
    }
    ms.sort_by(f64::total_cmp);
    let images = tp + fp + tn + fne;
    Ok(TouchReport {
        images,
        accuracy: ratio(tp + tn, images),
        precision: ratio(tp, tp + fp),
        recall: ratio(tp, tp + fne),
        ms_per_frame_median: percentile(&ms, 0.5),
        detector: detector.into(),
    })
}

/// `eval features`: the per-frame features of [`crate::perception::features`] for every video of
/// a slip dataset, as CSV (`object,grasp,camera,label,frame,` + the feature names), for training.
/// Returns the number of rows.
pub fn dump_features(dataset: &Path, out: &Path, mut progress: impl FnMut(&Path)) -> Result<u64, EvalError> {
    use crate::perception::features::{SlipFeatures, NAMES};
    use std::io::Write;
    let rows = read_labels(&dataset.join("grasps.csv"))?;
    let file = std::fs::File::create(out).map_err(|e| EvalError::File(out.into(), e.to_string()))?;
    let mut w = std::io::BufWriter::new(file);
    let io = |e: std::io::Error| EvalError::File(out.into(), e.to_string());
    writeln!(w, "object,grasp,camera,label,frame,{}", NAMES.join(",")).map_err(io)?;
    let mut features = SlipFeatures::new();
    let mut n = 0u64;
    let mut frame = Frame {
        seq: 0,
        captured: Instant::now(),
        width: FRAME_WIDTH,
        height: FRAME_HEIGHT,
        rgb: vec![0; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize],
        truth: None,
    };
    for row in &rows {
        for (camera, file) in &row.videos {
            let video = dataset.join(file);
            progress(&video);
            let mut frames = VideoFrames::open(&video)?;
            let mut k = 0u64;
            while frames.next_into(&mut frame.rgb)? {
                if k == 0 {
                    features.reset(&frame);
                }
                let f = features.push(&frame);
                let values: Vec<String> = f.iter().map(|v| format!("{v:.5}")).collect();
                writeln!(w, "{},{},{camera},{},{k},{}", row.object, row.grasp, row.label, values.join(","))
                    .map_err(io)?;
                k += 1;
                n += 1;
            }
            frames.finish()?;
        }
    }
    w.flush().map_err(io)?;
    Ok(n)
}
