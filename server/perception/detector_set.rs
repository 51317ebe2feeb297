//! The detector pairs by name, and the one place that builds a [`Perception`] from a name and a
//! models folder — for the live service (`perception.detector`) and `sixthfinger eval`
//! (`--detector`) alike.
//!
//! | name | touch | slip |
//! |---|---|---|
//! | `baseline` | [`DiffTouch`] | [`MarkerFlowSlip`] |
//! | `model` | [`LearnedTouch`] (`touch.onnx`) | [`LearnedSlip`] (`slip.onnx`) |
//! | `timesformer` | [`LearnedTouch`] (`touch.onnx`) | [`WindowSlip`] (`slip_timesformer.onnx` + `.json`) |
//! | `fused` | [`LearnedTouch`] (`touch.onnx`) | [`FusedSlip`]: the mean of the two slip models |
//!
//! A model file that is missing is replaced by the baseline detector (for `fused`, by the other
//! slip model while that one is there), and [`Built::fallbacks`] says so; a file that is there
//! but does not load is an error naming it.

use super::baseline::{DiffTouch, MarkerFlowSlip};
use super::model::{FusedSlip, LearnedSlip, LearnedTouch, ModelError, WindowSlip};
use super::{Perception, SlipDetector, TouchDetector};
use std::path::{Path, PathBuf};

/// File of the touch model in the models folder.
pub const TOUCH_MODEL: &str = "touch.onnx";
/// File of the feature-GRU slip model.
pub const SLIP_GRU_MODEL: &str = "slip.onnx";
/// File of the clip slip model; its sidecar is the same name with `.json`.
pub const SLIP_WINDOW_MODEL: &str = "slip_timesformer.onnx";

/// Which touch and slip detectors run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetectorSet {
    /// The non-learned baselines, tuned on the simulator.
    Baseline,
    /// The touch CNN and the feature GRU.
    Model,
    /// The touch CNN and the clip transformer.
    Timesformer,
    /// The touch CNN and the mean of the feature GRU and the clip transformer.
    Fused,
}

/// The detector sets by name, in [`DetectorSet`] order.
pub const NAMES: [&str; 4] = ["baseline", "model", "timesformer", "fused"];

impl DetectorSet {
    pub const ALL: [DetectorSet; 4] =
        [DetectorSet::Baseline, DetectorSet::Model, DetectorSet::Timesformer, DetectorSet::Fused];

    pub fn name(self) -> &'static str {
        NAMES[self as usize]
    }

    /// Builds the detectors, loading (and trying once) the models they need from `models_dir`.
    pub fn build(self, models_dir: &Path) -> Result<Built, ModelError> {
        let mut fallbacks = Vec::new();
        let perception = match self {
            DetectorSet::Baseline => Perception::baseline(),
            DetectorSet::Model => Perception::new(
                touch(models_dir, &mut fallbacks)?,
                slip(models_dir, SLIP_GRU_MODEL, LearnedSlip::load, &mut fallbacks)?,
            ),
            DetectorSet::Timesformer => Perception::new(
                touch(models_dir, &mut fallbacks)?,
                slip(models_dir, SLIP_WINDOW_MODEL, WindowSlip::load, &mut fallbacks)?,
            ),
            DetectorSet::Fused => {
                Perception::new(touch(models_dir, &mut fallbacks)?, fused(models_dir, &mut fallbacks)?)
            }
        };
        Ok(Built { perception, fallbacks })
    }
}

/// The touch model of `dir` if it is there, else the baseline (noted in `fallbacks`).
fn touch(dir: &Path, fallbacks: &mut Vec<Fallback>) -> Result<Box<dyn TouchDetector>, ModelError> {
    let path = dir.join(TOUCH_MODEL);
    if path.exists() {
        return Ok(Box::new(LearnedTouch::load(&path)?));
    }
    let baseline = DiffTouch::new();
    fallbacks.push(Fallback { missing: path, instead: baseline.name() });
    Ok(Box::new(baseline))
}

/// The slip model `file` of `dir` if it is there, else the baseline (noted in `fallbacks`).
fn slip<M: SlipDetector + 'static>(
    dir: &Path,
    file: &str,
    load: fn(&Path) -> Result<M, ModelError>,
    fallbacks: &mut Vec<Fallback>,
) -> Result<Box<dyn SlipDetector>, ModelError> {
    let path = dir.join(file);
    if path.exists() {
        return Ok(Box::new(load(&path)?));
    }
    let baseline = MarkerFlowSlip::new();
    fallbacks.push(Fallback { missing: path, instead: baseline.name() });
    Ok(Box::new(baseline))
}

/// Both slip models of `dir`, fused; with one missing, the other alone; with neither, the
/// baseline (each missing file noted in `fallbacks`).
fn fused(dir: &Path, fallbacks: &mut Vec<Fallback>) -> Result<Box<dyn SlipDetector>, ModelError> {
    let (gru, clip) = (dir.join(SLIP_GRU_MODEL), dir.join(SLIP_WINDOW_MODEL));
    let alone = |missing: PathBuf, detector: Box<dyn SlipDetector>, fallbacks: &mut Vec<Fallback>| {
        fallbacks.push(Fallback { missing, instead: detector.name() });
        Ok(detector)
    };
    match (gru.exists(), clip.exists()) {
        (true, true) => Ok(Box::new(FusedSlip::new(LearnedSlip::load(&gru)?, WindowSlip::load(&clip)?))),
        (true, false) => alone(clip, Box::new(LearnedSlip::load(&gru)?), fallbacks),
        (false, true) => alone(gru, Box::new(WindowSlip::load(&clip)?), fallbacks),
        (false, false) => {
            let baseline = slip(dir, SLIP_GRU_MODEL, LearnedSlip::load, fallbacks)?;
            alone(clip, baseline, fallbacks)
        }
    }
}

/// A [`Perception`] and what had to replace a missing model.
pub struct Built {
    pub perception: Perception,
    pub fallbacks: Vec<Fallback>,
}

/// A model file that was not there, and the baseline detector that runs instead.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Fallback {
    pub missing: PathBuf,
    pub instead: &'static str,
}

impl std::fmt::Display for Fallback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} not found: falling back to {}", self.missing.display(), self.instead)
    }
}

/// A name that is not a detector set.
/// `perception.detector`: a [`DetectorSet`] by name, or "auto".
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DetectorChoice {
    /// The baselines with the simulated sensor, `fused` with real gel (a GelSight Mini or a
    /// replayed recording): on simulated gel the baseline answers a slip sooner, and the
    /// simulated closed-loop tests are tuned to it; on real gel it is at chance, and of the
    /// learned sets `fused` scores best in the model card.
    #[default]
    Auto,
    Fixed(DetectorSet),
}

impl DetectorChoice {
    /// The detector set for a sensor that shows real gel (`true`) or the simulator's (`false`).
    pub fn resolve(self, real_gel: bool) -> DetectorSet {
        match self {
            DetectorChoice::Fixed(set) => set,
            DetectorChoice::Auto if real_gel => DetectorSet::Fused,
            DetectorChoice::Auto => DetectorSet::Baseline,
        }
    }
}

impl TryFrom<String> for DetectorChoice {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        if s == "auto" {
            return Ok(DetectorChoice::Auto);
        }
        s.parse()
            .map(DetectorChoice::Fixed)
            .map_err(|_| format!("unknown detector \"{s}\": use auto, {}", NAMES.join(", ")))
    }
}

impl From<DetectorChoice> for String {
    fn from(c: DetectorChoice) -> String {
        match c {
            DetectorChoice::Auto => "auto".into(),
            DetectorChoice::Fixed(set) => set.name().into(),
        }
    }
}

/// `[perception]`: which touch and slip detectors the service runs, and where their models are.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// "auto", or a detector set: "baseline", "model", "timesformer", "fused" (see
    /// [`DetectorChoice`]).
    pub detector: DetectorChoice,
    /// Folder of touch.onnx, slip.onnx and slip_timesformer.onnx (with its .json). A relative
    /// path is resolved against the working directory of the process; an installation names an
    /// absolute one. A missing model falls back to its baseline, with a warning.
    pub models_dir: std::path::PathBuf,
}

impl Default for Config {
    fn default() -> Self {
        Config { detector: DetectorChoice::Auto, models_dir: std::path::PathBuf::from("models") }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), crate::validate::Invalid> {
        if self.models_dir.as_os_str().is_empty() {
            return Err(crate::validate::Invalid::new(
                "models_dir",
                "\"\"",
                "must name the folder of the model files, e.g. \"models\" or \"/usr/local/share/sixthfinger/models\"",
            ));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown detector \"{0}\": available are {names}", names = NAMES.join(", "))]
pub struct UnknownDetectorSet(pub String);

impl std::str::FromStr for DetectorSet {
    type Err = UnknownDetectorSet;
    fn from_str(s: &str) -> Result<DetectorSet, UnknownDetectorSet> {
        DetectorSet::ALL.into_iter().find(|d| d.name() == s).ok_or_else(|| UnknownDetectorSet(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_an_unknown_one_lists_the_choices() {
        for d in DetectorSet::ALL {
            assert_eq!(d.name().parse::<DetectorSet>(), Ok(d));
        }
        let e = "gru".parse::<DetectorSet>().unwrap_err().to_string();
        assert_eq!(e, "unknown detector \"gru\": available are baseline, model, timesformer, fused");
    }

    #[test]
    fn missing_models_fall_back_to_the_baselines_and_say_which_file() {
        let empty = tempfile::tempdir().unwrap();
        let note = |file: &str, instead: &str| {
            format!("{} not found: falling back to {instead}", empty.path().join(file).display())
        };
        for (set, slip_files) in [
            (DetectorSet::Model, &[SLIP_GRU_MODEL][..]),
            (DetectorSet::Timesformer, &[SLIP_WINDOW_MODEL]),
            (DetectorSet::Fused, &[SLIP_GRU_MODEL, SLIP_WINDOW_MODEL]),
        ] {
            let built = set.build(empty.path()).unwrap();
            assert_eq!(built.perception.names(), ("diff-baseline", "marker-flow-baseline"));
            let notes: Vec<String> = built.fallbacks.iter().map(|f| f.to_string()).collect();
            let mut expected = vec![note(TOUCH_MODEL, "diff-baseline")];
            expected.extend(slip_files.iter().map(|f| note(f, "marker-flow-baseline")));
            assert_eq!(notes, expected, "{}", set.name());
        }
        assert!(DetectorSet::Baseline.build(empty.path()).unwrap().fallbacks.is_empty());
    }

    #[test]
    fn a_model_file_that_does_not_load_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let touch = dir.path().join(TOUCH_MODEL);
        std::fs::write(&touch, "this is not an ONNX file\n").unwrap();
        let e = DetectorSet::Model.build(dir.path()).err().expect("a broken touch.onnx is refused").to_string();
        assert!(e.contains(&touch.display().to_string()), "{e}");
        std::fs::remove_file(&touch).unwrap();
        // A clip model without its sidecar cannot know its clip: the sidecar is named.
        std::fs::write(dir.path().join(SLIP_WINDOW_MODEL), "not ONNX either").unwrap();
        let e = DetectorSet::Timesformer.build(dir.path()).err().expect("no sidecar").to_string();
        assert!(e.contains("slip_timesformer.json"), "{e}");
    }
}
