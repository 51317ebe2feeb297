//! `sixthfinger eval slip|touch`: the live detectors over labelled datasets, frame by frame, as
//! the control thread runs them. Other tools call this; its JSON keys are an interface.
//!
//! Slip: every camera video of `grasps.csv` is streamed at its frame rate through [`Perception`]
//! with the reference taken from its first frame (as the controller takes it at Start). A slip
//! event counts once the contact has lasted the controller's settle time (the controller watches
//! for slip only from Holding on); a slip that began while it settled counts at the end of the
//! settle time, where the controller starts acting on it. A video is predicted `slip` if such an
//! event fires; a grasp is `slip` if any of its cameras fired. Nothing looks ahead: a decision at
//! frame k depends only on frames 0..=k (`tests/eval.rs` checks it), and the clip length is never
//! used.

use crate::domain::settings::GraspSettings;
use crate::perception::detector_set::{BuildError, UnknownDetectorSet};
use crate::perception::model::ModelError;
use crate::perception::{DetectorSet, Perception, SlipEvents};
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
    #[error(transparent)]
    Detector(#[from] UnknownDetectorSet),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Detectors(#[from] BuildError),
    #[error("{0}")]
    Dataset(String),
}

/// The detectors `--detector` can name (see [`DetectorSet`]).
pub const DETECTORS: &[&str] = &crate::perception::detector_set::NAMES;

/// The models shipped in the repository, where `eval` looks by default.
pub fn default_models_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

/// The perception stack `name` stands for, its models loaded from `models_dir`: a model file
/// that is missing or does not load is an error naming it.
pub fn perception(name: &str, models_dir: &Path) -> Result<Perception, EvalError> {
    let set: DetectorSet = name.parse()?;
    Ok(set.build(models_dir)?)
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

/// Runs `perception` over frames as they arrive, with the controller's thresholds and settle time;
/// the first frame resets it (the untouched reference, no slip history), as Start does.
pub struct StreamingSlip<'a> {
    perception: &'a mut Perception,
    touch_threshold: f32,
    slip_threshold: f32,
    settle_frames: u64,
    contact_frames: u64,
    /// Slip is watched, as the controller watches it from Holding on.
    watching: bool,
    events: SlipEvents,
    started: bool,
}

impl<'a> StreamingSlip<'a> {
    pub fn new(perception: &'a mut Perception, settings: &GraspSettings, settle: Duration, fps: f64) -> Self {
        perception.warm_up();
        StreamingSlip {
            perception,
            touch_threshold: settings.touch_threshold,
            slip_threshold: settings.slip_threshold,
            settle_frames: (settle.as_secs_f64() * fps).ceil() as u64,
            contact_frames: 0,
            watching: false,
            events: SlipEvents::default(),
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
        // As the controller, which watches slip once the grip has settled, or from a slip the
        // detector is sure of while it settles, on.
        self.watching = p.in_contact && (self.watching || p.sure || self.contact_frames > self.settle_frames);
        let counts = self.events.update(p.slipping, self.watching);
        (p.in_contact, p.slipping, counts)
    }
}

/// Streams one video through `perception`, reset at its first frame: the detectors are built once
/// per evaluation, not once per video.
pub fn run_video(
    video: &Path,
    perception: &mut Perception,
    settings: &GraspSettings,
    settle: Duration,
) -> Result<Decisions, EvalError> {
    let mut frames = VideoFrames::open(video)?;
    let fps = frames.probe().fps;
    let mut slip = StreamingSlip::new(perception, settings, settle, fps);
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

/// `eval slip` over a dataset folder, with the detectors `detector` names (models from `models_dir`).
pub fn eval_slip(
    dataset: &Path,
    detector: &str,
    models_dir: &Path,
    mut progress: impl FnMut(&VideoResult),
) -> Result<SlipReport, EvalError> {
    let mut perception = perception(detector, models_dir)?;
    let rows = read_labels(&dataset.join("grasps.csv"))?;
    let settings = GraspSettings::default();
    let settle = Duration::from_millis(crate::control::Config::default().settle_ms as u64);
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
            let d = run_video(&dataset.join(file), &mut perception, &settings, settle)?;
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
/// The touch model rates each image on its own. The baseline compares with the untouched gel,
/// which a single image does not show: for it `touch.csv` needs a `reference` column naming an
/// untouched image of the same sensor (other detectors ignore the column).
/// The label of an image is read only to score the decision, never before it.
pub fn eval_touch(dataset: &Path, detector: &str, models_dir: &Path) -> Result<TouchReport, EvalError> {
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
    let mut perception = perception(detector, models_dir)?;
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
        if perception.touch_needs_reference() {
            let reference = cr.map(|c| f[c].to_string()).filter(|r| !r.is_empty());
            let Some(reference) = reference else {
                let touch = perception.names().0;
                return Err(bad(format!(
                    "line {}: the touch detector of `{detector}` ({touch}) compares with the untouched gel: add a `reference` column naming an untouched image of the same sensor",
                    n + 2
                )));
            };
            if current_reference.as_deref() != Some(reference.as_str()) {
                perception.reset(&load_frame(&dataset.join(&reference))?);
                current_reference = Some(reference);
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::{SlipDetector, TouchDetector};

    /// Probabilities recorded beforehand, replayed one per frame: the gates under test see exactly
    /// these.
    struct Replayed {
        probabilities: Vec<f32>,
        next: usize,
    }

    impl Replayed {
        fn take(&mut self) -> f32 {
            let p = self.probabilities[self.next.min(self.probabilities.len() - 1)];
            self.next += 1;
            p
        }
    }

    impl TouchDetector for Replayed {
        fn name(&self) -> &'static str {
            "replayed-touch"
        }
        fn needs_reference(&self) -> bool {
            false
        }
        fn set_reference(&mut self, _: &Frame) {}
        fn touch_probability(&mut self, _: &Frame) -> f32 {
            self.take()
        }
    }

    impl SlipDetector for Replayed {
        fn name(&self) -> &'static str {
            "replayed-slip"
        }
        fn reset(&mut self) {}
        fn slip_probability(&mut self, _: &Frame) -> f32 {
            self.take()
        }
    }

    /// The frames at which a counted slip event fires, for touch and slip probabilities per frame.
    fn counted(touch: &[f32], slip: &[f32]) -> Vec<usize> {
        let replay = |p: &[f32]| Replayed { probabilities: p.to_vec(), next: 0 };
        let mut perception = Perception::new(Box::new(replay(touch)), Box::new(replay(slip)));
        let mut stream =
            StreamingSlip::new(&mut perception, &GraspSettings::default(), Duration::from_millis(200), 25.0);
        let frame = Frame { seq: 0, captured: Instant::now(), width: 4, height: 4, rgb: vec![0; 48], truth: None };
        (0..touch.len()).filter(|_| stream.push(&frame).2).collect()
    }

    #[test]
    fn a_slip_counts_once_past_the_settle_time_even_if_it_began_before() {
        let touch = [1.0; 30];
        // In contact from frame 1 (2 frames up); settled after 5 more. A slip from frame 2 on is
        // on (2 frames up) at frame 3, inside the settle time: it counts when the grip settles,
        // at the first frame with more than 5 frames of contact, and only once.
        let mut slip = [0.0; 30];
        slip[2..20].fill(0.9);
        assert_eq!(counted(&touch, &slip), vec![6]);
        // A second slip after the first has ended (3 frames down) is a second event, at its onset.
        slip[25..].fill(0.9);
        assert_eq!(counted(&touch, &slip), vec![6, 26]);
        // A slip that starts after the settle time counts at its onset.
        let mut late = [0.0; 30];
        late[10..].fill(0.9);
        assert_eq!(counted(&touch, &late), vec![11]);
    }
}
