//! The detector pairs by name, and the one place that builds a [`Perception`] from a name and a
//! models folder — for the live service (`perception.detector`) and `sixthfinger eval`
//! (`--detector`) alike.
//!
//! | name | touch | slip | files |
//! |---|---|---|---|
//! | `baseline` | [`DiffTouch`](super::baseline::DiffTouch) | [`MarkerFlowSlip`](super::baseline::MarkerFlowSlip) | none |
//! | `model` | [`LearnedTouch`] | [`LearnedSlip`] | `touch.onnx`, `slip.onnx` |
//! | `timesformer` | [`LearnedTouch`] | [`WindowSlip`] | `touch.onnx`, `slip_timesformer.onnx` + `.json` |
//! | `fused` | [`LearnedTouch`] | [`FusedSlip`]: the mean of the two slip models | all four |
//!
//! A set is built whole or not at all: a file that is missing, unreadable or of the wrong shape
//! is an error naming it, never a silent swap for a baseline, which is at chance on real gel.
//! What was built says which files, by SHA-256, judge every grasp ([`Provenance`]).

use super::model::{FusedSlip, LearnedSlip, LearnedTouch, ModelError, WindowSlip};
use super::Perception;
use crate::provenance::{ModelFile, Provenance};
use std::path::{Path, PathBuf};

/// File of the touch model in the models folder.
pub const TOUCH_MODEL: &str = "touch.onnx";
/// File of the feature-GRU slip model.
pub const SLIP_GRU_MODEL: &str = "slip.onnx";
/// File of the clip slip model; its sidecar is the same name with `.json`.
pub const SLIP_WINDOW_MODEL: &str = "slip_timesformer.onnx";
/// The clip slip model's sidecar: its clip's frames, stride and block size.
pub const SLIP_WINDOW_SIDECAR: &str = "slip_timesformer.json";

/// What the dashboard and the state say while the baselines rate real gel.
pub const BASELINE_ON_REAL_GEL: &str = "slip detection is the non-learned baseline: it is at chance on real gel \
     (set [perception] models_dir to the folder of the model files to run the learned detectors)";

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

    /// The files of the models folder this set loads.
    pub fn files(self) -> &'static [&'static str] {
        match self {
            DetectorSet::Baseline => &[],
            DetectorSet::Model => &[TOUCH_MODEL, SLIP_GRU_MODEL],
            DetectorSet::Timesformer => &[TOUCH_MODEL, SLIP_WINDOW_MODEL, SLIP_WINDOW_SIDECAR],
            DetectorSet::Fused => &[TOUCH_MODEL, SLIP_GRU_MODEL, SLIP_WINDOW_MODEL, SLIP_WINDOW_SIDECAR],
        }
    }

    /// Builds the detectors, loading (and trying once) every model they need from `models_dir`.
    pub fn build(self, models_dir: &Path) -> Result<Perception, BuildError> {
        let missing: Vec<&'static str> =
            self.files().iter().copied().filter(|f| !models_dir.join(f).is_file()).collect();
        if !missing.is_empty() {
            return Err(BuildError::Missing { set: self.name(), dir: absolute(models_dir), missing });
        }
        let hash = |file: &&str| {
            let path = models_dir.join(file);
            ModelFile::hash(&path).map_err(|e| ModelError::new(&path, e))
        };
        let models = self.files().iter().map(hash).collect::<Result<Vec<_>, _>>()?;
        let path = |file: &str| models_dir.join(file);
        let perception = match self {
            DetectorSet::Baseline => Perception::baseline(),
            DetectorSet::Model => Perception::new(
                Box::new(LearnedTouch::load(&path(TOUCH_MODEL))?),
                Box::new(LearnedSlip::load(&path(SLIP_GRU_MODEL))?),
            ),
            DetectorSet::Timesformer => Perception::new(
                Box::new(LearnedTouch::load(&path(TOUCH_MODEL))?),
                Box::new(WindowSlip::load(&path(SLIP_WINDOW_MODEL))?),
            ),
            DetectorSet::Fused => Perception::new(
                Box::new(LearnedTouch::load(&path(TOUCH_MODEL))?),
                Box::new(FusedSlip::new(
                    LearnedSlip::load(&path(SLIP_GRU_MODEL))?,
                    WindowSlip::load(&path(SLIP_WINDOW_MODEL))?,
                )),
            ),
        };
        let (touch, slip) = perception.names();
        let provenance = Provenance { set: self.name().into(), touch: touch.into(), slip: slip.into(), models };
        Ok(perception.judged_by(provenance))
    }
}

/// `path` made absolute against the working directory, for messages: a relative models folder
/// is resolved against wherever the service was started, which is what the reader must see.
fn absolute(path: &Path) -> PathBuf {
    std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
}

/// Why a detector set could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error(
        "the `{set}` detectors need {files} in {dir}, which {has}: point [perception] models_dir (or --models) at \
         the folder that holds the model files (the source tree's models/ folder), or copy them there",
        files = missing.join(", "),
        dir = dir.display(),
        has = if missing.len() == 1 { "is not there" } else { "are not there" },
    )]
    Missing { set: &'static str, dir: PathBuf, missing: Vec<&'static str> },
    #[error(transparent)]
    Load(#[from] ModelError),
}

/// The detectors the service runs, and what it tells the dashboard about them.
pub struct InForce {
    pub perception: Perception,
    pub status: Status,
}

/// The detectors in force, as `GET /api/v1/state` and the dashboard show them.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Status {
    /// `perception.detector` as configured: `auto` or a set's name.
    pub choice: String,
    #[serde(flatten)]
    pub provenance: Provenance,
    /// Set while a baseline rates real gel ([`BASELINE_ON_REAL_GEL`]): a standing alarm.
    pub alarm: Option<&'static str>,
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
    /// absolute one. A model the detectors need that is missing or does not load stops start-up.
    pub models_dir: std::path::PathBuf,
    /// Lets `auto` run the non-learned baselines on real gel when the models are missing, under
    /// a standing dashboard alarm; without it, start-up stops.
    pub allow_baselines_on_real_gel: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            detector: DetectorChoice::Auto,
            models_dir: std::path::PathBuf::from("models"),
            allow_baselines_on_real_gel: false,
        }
    }
}

/// The detectors of `[perception]` could not be set up.
#[derive(Debug, thiserror::Error)]
#[error("cannot set up the `{set}` detectors (perception.detector = \"{choice}\"{why}): {problem}{hint}")]
pub struct SetupError {
    pub choice: String,
    pub set: &'static str,
    /// Why `auto` chose this set, if it did.
    why: &'static str,
    pub problem: Box<BuildError>,
    hint: &'static str,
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

    /// Builds the detectors for a sensor that shows real gel (`true`) or the simulator's: an
    /// explicit choice is built or refused; `auto` builds `fused` on real gel, and only with
    /// `allow_baselines_on_real_gel` runs the baselines instead when its files are missing.
    /// Wherever the baselines rate real gel, the status carries the alarm.
    pub fn build(&self, real_gel: bool) -> Result<InForce, SetupError> {
        let set = self.detector.resolve(real_gel);
        let auto = self.detector == DetectorChoice::Auto;
        let perception = match set.build(&self.models_dir) {
            Ok(p) => p,
            Err(BuildError::Missing { .. }) if auto && real_gel && self.allow_baselines_on_real_gel => {
                DetectorSet::Baseline.build(&self.models_dir).expect("the baselines need no file")
            }
            Err(problem) => {
                let missing = matches!(problem, BuildError::Missing { .. });
                return Err(SetupError {
                    choice: self.detector.into(),
                    set: set.name(),
                    why: if auto && real_gel { ", with a sensor that shows real gel" } else { "" },
                    problem: Box::new(problem),
                    hint: if auto && real_gel && missing {
                        "; only `allow_baselines_on_real_gel = true` in [perception] runs the non-learned \
                         baselines instead, and they are at chance on real gel"
                    } else {
                        ""
                    },
                });
            }
        };
        let provenance = perception.provenance().clone();
        let alarm = (real_gel && provenance.set == DetectorSet::Baseline.name()).then_some(BASELINE_ON_REAL_GEL);
        Ok(InForce { perception, status: Status { choice: self.detector.into(), provenance, alarm } })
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

    fn shipped() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
    }

    /// A folder holding `files` copied from the shipped models.
    fn with(files: &[&str]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for f in files {
            std::fs::copy(shipped().join(f), dir.path().join(f)).unwrap();
        }
        dir
    }

    fn config(detector: DetectorChoice, dir: &Path, allow: bool) -> Config {
        Config { detector, models_dir: dir.to_path_buf(), allow_baselines_on_real_gel: allow }
    }

    #[test]
    fn names_parse_back_and_an_unknown_one_lists_the_choices() {
        for d in DetectorSet::ALL {
            assert_eq!(d.name().parse::<DetectorSet>(), Ok(d));
        }
        let e = "gru".parse::<DetectorSet>().unwrap_err().to_string();
        assert_eq!(e, "unknown detector \"gru\": available are baseline, model, timesformer, fused");
    }

    #[test]
    fn a_learned_set_with_a_file_missing_is_refused_naming_the_file_and_the_folder() {
        let empty = tempfile::tempdir().unwrap();
        for set in [DetectorSet::Model, DetectorSet::Timesformer, DetectorSet::Fused] {
            let e = set.build(empty.path()).err().expect("no model files").to_string();
            for file in set.files() {
                assert!(e.contains(file), "{}: {e}", set.name());
            }
            assert!(e.contains(&empty.path().display().to_string()) && e.contains("models_dir"), "{e}");
        }
        // One file short of `fused`: refused, not run as the other slip model alone.
        let three = with(&[TOUCH_MODEL, SLIP_WINDOW_MODEL, SLIP_WINDOW_SIDECAR]);
        let e = DetectorSet::Fused.build(three.path()).err().expect("slip.onnx is missing").to_string();
        assert!(e.contains("need slip.onnx in") && e.contains("is not there"), "{e}");
        assert!(!e.contains(TOUCH_MODEL), "only the missing file is named: {e}");
        let baseline = DetectorSet::Baseline.build(empty.path()).unwrap();
        assert_eq!(baseline.names(), ("diff-baseline", "marker-flow-baseline"));
        assert!(baseline.provenance().models.is_empty());
    }

    #[test]
    fn a_model_file_that_does_not_load_is_an_error_naming_it() {
        let dir = with(&[SLIP_GRU_MODEL]);
        let touch = dir.path().join(TOUCH_MODEL);
        std::fs::write(&touch, "this is not an ONNX file\n").unwrap();
        let e = DetectorSet::Model.build(dir.path()).err().expect("a broken touch.onnx is refused").to_string();
        assert!(e.contains(&touch.display().to_string()), "{e}");
    }

    #[test]
    fn auto_runs_the_baselines_on_simulated_gel_and_needs_the_models_on_real_gel() {
        let empty = tempfile::tempdir().unwrap();
        let sim = config(DetectorChoice::Auto, empty.path(), false).build(false).unwrap();
        assert_eq!((sim.status.provenance.set.as_str(), sim.status.alarm), ("baseline", None));

        let e = config(DetectorChoice::Auto, empty.path(), false).build(true).err().expect("refused").to_string();
        assert!(e.contains("`fused`") && e.contains("perception.detector = \"auto\""), "{e}");
        assert!(e.contains("touch.onnx") && e.contains("allow_baselines_on_real_gel = true"), "{e}");

        let allowed = config(DetectorChoice::Auto, empty.path(), true).build(true).unwrap();
        assert_eq!(allowed.status.provenance.set, "baseline");
        assert_eq!(allowed.status.alarm, Some(BASELINE_ON_REAL_GEL));

        // The allowance is `auto`'s alone: an explicit choice is built or refused.
        let e = config(DetectorChoice::Fixed(DetectorSet::Model), empty.path(), true).build(true).err();
        let e = e.expect("an explicit `model` without its files is refused").to_string();
        assert!(e.contains("slip.onnx") && !e.contains("allow_baselines_on_real_gel"), "{e}");
        // Chosen by name on real gel, the baselines run, under the same alarm.
        let chosen = config(DetectorChoice::Fixed(DetectorSet::Baseline), empty.path(), false).build(true).unwrap();
        assert_eq!(chosen.status.alarm, Some(BASELINE_ON_REAL_GEL));
    }

    #[test]
    fn a_broken_model_is_refused_under_auto_even_where_the_baselines_are_allowed() {
        let dir = with(&[SLIP_GRU_MODEL, SLIP_WINDOW_MODEL, SLIP_WINDOW_SIDECAR]);
        std::fs::write(dir.path().join(TOUCH_MODEL), b"\x08\x07truncated").unwrap();
        let e = config(DetectorChoice::Auto, dir.path(), true).build(true).err().expect("refused").to_string();
        assert!(e.contains(&dir.path().join(TOUCH_MODEL).display().to_string()), "{e}");
    }

    #[test]
    fn what_was_built_names_each_file_it_loaded_by_its_hash() {
        let built = DetectorSet::Timesformer.build(&shipped()).unwrap();
        let p = built.provenance();
        assert_eq!(
            (p.set.as_str(), p.touch.as_str(), p.slip.as_str()),
            ("timesformer", "touch-cnn", "slip-timesformer")
        );
        let files: Vec<&str> = p.models.iter().map(|m| m.file.as_str()).collect();
        assert_eq!(files, DetectorSet::Timesformer.files());
        for m in &p.models {
            assert!(m.sha256.len() == 64 && m.sha256.bytes().all(|b| b.is_ascii_hexdigit()), "{m:?}");
        }
        assert_ne!(p.models[0].sha256, p.models[1].sha256);
    }
}
