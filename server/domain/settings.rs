//! The grasp parameters a therapist tunes at run time (force step, currents, thresholds).

use crate::units::Milliamps;
use serde::{Deserialize, Serialize};

/// How the grip answers a slip, and whether it eases off when no slip is seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StepRule {
    /// The therapist's step on every slip.
    #[default]
    Fixed,
    /// The step scaled by how sure the detector is: half the step just over the slip
    /// threshold, twice the step at certainty.
    Scaled,
    /// The fixed step; and after `RELAX_AFTER` (`control::force`) without slip, the grip eases off by
    /// `RELAX_STEP` every `RELAX_EVERY` towards `RELAX_MARGIN` above the grip the
    /// object last slipped at, as a human hand settles 10–40 % above its slip limit.
    Relax,
}

impl StepRule {
    pub fn as_str(self) -> &'static str {
        match self {
            StepRule::Fixed => "fixed",
            StepRule::Scaled => "scaled",
            StepRule::Relax => "relax",
        }
    }

    /// The largest step this rule takes, in therapist's steps.
    pub fn max_step_factor(self) -> f32 {
        match self {
            StepRule::Scaled => SCALED_MAX,
            StepRule::Fixed | StepRule::Relax => 1.0,
        }
    }
}

/// The scaled step's range, in therapist's steps.
pub const SCALED_MIN: f32 = 0.5;
pub const SCALED_MAX: f32 = 2.0;
/// Runtime-adjustable grasp parameters. Validated as a whole: every change goes through
/// [`GraspSettings::validate`] before the control thread sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspSettings {
    /// Current limit while the finger travels towards the object (low, so first contact is gentle).
    pub approach_current_ma: Milliamps,
    /// Grip current set once touch is detected.
    pub initial_current_ma: Milliamps,
    /// How much each slip raises the grip current.
    pub force_step_ma: Milliamps,
    /// The grip current is never raised above this.
    pub max_current_ma: Milliamps,
    /// Minimum time between two force steps, so the grip can take effect before the next raise.
    pub refractory_ms: u32,
    /// Touch probability above which contact is declared.
    pub touch_threshold: f32,
    /// Slip probability above which a slip event fires.
    pub slip_threshold: f32,
    /// Whether the patient's button starts and releases grasps.
    pub patient_button: bool,
    /// How big each step is, and whether the grip eases off when no slip is seen.
    pub force_policy: StepRule,
}

impl Default for GraspSettings {
    fn default() -> Self {
        GraspSettings {
            approach_current_ma: Milliamps(150),
            initial_current_ma: Milliamps(300),
            force_step_ma: Milliamps(100),
            max_current_ma: Milliamps(1500),
            refractory_ms: 120,
            touch_threshold: 0.5,
            slip_threshold: 0.5,
            patient_button: true,
            force_policy: StepRule::Fixed,
        }
    }
}

impl GraspSettings {
    /// Whether these settings can only make the finger grip less hard, or raise its grip less
    /// often, than `before`: no current is higher and force steps come no sooner.
    pub fn no_riskier_than(&self, before: &GraspSettings) -> bool {
        self.approach_current_ma <= before.approach_current_ma
            && self.initial_current_ma <= before.initial_current_ma
            && self.force_step_ma <= before.force_step_ma
            && self.max_current_ma <= before.max_current_ma
            && self.refractory_ms >= before.refractory_ms
            && (before.patient_button || !self.patient_button)
            && self.force_policy.max_step_factor() <= before.force_policy.max_step_factor()
    }
}

/// A setting that cannot be accepted, naming the field so a form or script can point at it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct SettingsError {
    pub field: String,
    pub reason: String,
}

/// A partial update as sent by `PUT /settings`: absent fields keep their value.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SettingsPatch {
    pub approach_current_ma: Option<Milliamps>,
    pub initial_current_ma: Option<Milliamps>,
    pub force_step_ma: Option<Milliamps>,
    pub max_current_ma: Option<Milliamps>,
    pub refractory_ms: Option<u32>,
    pub touch_threshold: Option<f32>,
    pub slip_threshold: Option<f32>,
    pub patient_button: Option<bool>,
    pub force_policy: Option<StepRule>,
}

impl SettingsPatch {
    /// Parses a JSON object field by field, so a bad value is reported with its field's name.
    pub fn from_json(map: &serde_json::Map<String, serde_json::Value>) -> Result<SettingsPatch, SettingsError> {
        for (key, value) in map {
            let one = serde_json::Map::from_iter([(key.clone(), value.clone())]);
            serde_json::from_value::<SettingsPatch>(serde_json::Value::Object(one)).map_err(|e| SettingsError {
                field: key.clone(),
                reason: e.to_string().replace(" at line 1 column 0", ""),
            })?;
        }
        serde_json::from_value(serde_json::Value::Object(map.clone()))
            .map_err(|e| SettingsError { field: "settings".into(), reason: e.to_string() })
    }
}

impl GraspSettings {
    /// Checks every field; `hard_max` is the installation's absolute current ceiling
    /// (`safety.hard_max_current_ma` in the config), which no setting may pass.
    pub fn validate(&self, hard_max: Milliamps) -> Result<(), SettingsError> {
        let err = |field: &str, reason: String| Err(SettingsError { field: field.to_string(), reason });
        let positive = |field, v: Milliamps| {
            if v.0 <= 0 {
                err(field, format!("must be a positive current in mA, got {}", v.0))
            } else {
                Ok(())
            }
        };
        positive("approach_current_ma", self.approach_current_ma)?;
        positive("initial_current_ma", self.initial_current_ma)?;
        positive("force_step_ma", self.force_step_ma)?;
        positive("max_current_ma", self.max_current_ma)?;
        if self.max_current_ma > hard_max {
            return err(
                "max_current_ma",
                format!(
                    "{} is above this installation's hard limit of {} (safety.hard_max_current_ma in the config)",
                    self.max_current_ma, hard_max
                ),
            );
        }
        if self.initial_current_ma > self.max_current_ma {
            return err(
                "initial_current_ma",
                format!(
                    "{} is above the cap max_current_ma = {}; lower it or raise the cap",
                    self.initial_current_ma, self.max_current_ma
                ),
            );
        }
        if self.approach_current_ma > self.max_current_ma {
            return err(
                "approach_current_ma",
                format!("{} is above the cap max_current_ma = {}", self.approach_current_ma, self.max_current_ma),
            );
        }
        if self.force_step_ma > self.max_current_ma {
            return err(
                "force_step_ma",
                format!("{} is larger than the cap max_current_ma = {}", self.force_step_ma, self.max_current_ma),
            );
        }
        if !(10..=5000).contains(&self.refractory_ms) {
            return err("refractory_ms", format!("must be between 10 and 5000 ms, got {}", self.refractory_ms));
        }
        for (field, v) in [("touch_threshold", self.touch_threshold), ("slip_threshold", self.slip_threshold)] {
            if !(v > 0.0 && v < 1.0) {
                return err(field, format!("must be a probability strictly between 0 and 1, got {v}"));
            }
        }
        Ok(())
    }

    /// The settings with `patch` applied; not yet validated.
    pub fn patched(&self, patch: &SettingsPatch) -> GraspSettings {
        GraspSettings {
            approach_current_ma: patch.approach_current_ma.unwrap_or(self.approach_current_ma),
            initial_current_ma: patch.initial_current_ma.unwrap_or(self.initial_current_ma),
            force_step_ma: patch.force_step_ma.unwrap_or(self.force_step_ma),
            max_current_ma: patch.max_current_ma.unwrap_or(self.max_current_ma),
            refractory_ms: patch.refractory_ms.unwrap_or(self.refractory_ms),
            touch_threshold: patch.touch_threshold.unwrap_or(self.touch_threshold),
            slip_threshold: patch.slip_threshold.unwrap_or(self.slip_threshold),
            patient_button: patch.patient_button.unwrap_or(self.patient_button),
            force_policy: patch.force_policy.unwrap_or(self.force_policy),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HARD: Milliamps = Milliamps(2000);

    #[test]
    fn lower_currents_and_slower_steps_are_no_riskier_and_nothing_else_is() {
        let d = GraspSettings::default();
        assert!(d.no_riskier_than(&d));
        let safer = GraspSettings { max_current_ma: Milliamps(900), refractory_ms: 300, ..d.clone() };
        assert!(safer.no_riskier_than(&d));
        assert!(!d.no_riskier_than(&safer));
        let step = GraspSettings { force_step_ma: Milliamps(150), ..d.clone() };
        assert!(!step.no_riskier_than(&d), "a bigger force step grips harder sooner");
        let quick = GraspSettings { refractory_ms: 100, ..d.clone() };
        assert!(!quick.no_riskier_than(&d), "steps that come sooner");
        let off = GraspSettings { patient_button: false, ..d.clone() };
        assert!(off.no_riskier_than(&d), "switching the patient's button off");
        assert!(!d.no_riskier_than(&off), "switching it on lets a press start a grasp");
        let fixed = GraspSettings { force_policy: StepRule::Fixed, ..d.clone() };
        let relax = GraspSettings { force_policy: StepRule::Relax, ..d.clone() };
        assert!(relax.no_riskier_than(&fixed) && fixed.no_riskier_than(&relax), "easing off takes no bigger steps");
        let scaled = GraspSettings { force_policy: StepRule::Scaled, ..d.clone() };
        assert!(!scaled.no_riskier_than(&fixed), "the scaled step can be twice the step");
        assert!(fixed.no_riskier_than(&scaled));
    }

    #[test]
    fn defaults_are_valid() {
        GraspSettings::default().validate(HARD).unwrap();
    }

    #[test]
    fn each_bad_field_is_named() {
        let cases: [(SettingsPatch, &str); 6] = [
            (SettingsPatch { force_step_ma: Some(Milliamps(0)), ..Default::default() }, "force_step_ma"),
            (SettingsPatch { max_current_ma: Some(Milliamps(2500)), ..Default::default() }, "max_current_ma"),
            (SettingsPatch { initial_current_ma: Some(Milliamps(1600)), ..Default::default() }, "initial_current_ma"),
            (SettingsPatch { refractory_ms: Some(1), ..Default::default() }, "refractory_ms"),
            (SettingsPatch { slip_threshold: Some(1.0), ..Default::default() }, "slip_threshold"),
            (SettingsPatch { touch_threshold: Some(f32::NAN), ..Default::default() }, "touch_threshold"),
        ];
        for (patch, field) in cases {
            let e = GraspSettings::default().patched(&patch).validate(HARD).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        }
    }

    #[test]
    fn json_patch_errors_name_the_field() {
        let map = |v: serde_json::Value| v.as_object().unwrap().clone();
        let e = SettingsPatch::from_json(&map(serde_json::json!({"force_step_ma": "lots"}))).unwrap_err();
        assert_eq!(e.field, "force_step_ma");
        let e = SettingsPatch::from_json(&map(serde_json::json!({"force_stepp": 10}))).unwrap_err();
        assert_eq!(e.field, "force_stepp");
        assert!(e.reason.contains("unknown field"), "{}", e.reason);
        let p = SettingsPatch::from_json(&map(serde_json::json!({"refractory_ms": 200}))).unwrap();
        assert_eq!(p.refractory_ms, Some(200));
    }

    #[test]
    fn patch_keeps_absent_fields() {
        let s = GraspSettings::default();
        let p = s.patched(&SettingsPatch { force_step_ma: Some(Milliamps(40)), ..Default::default() });
        assert_eq!(p.force_step_ma, Milliamps(40));
        assert_eq!(p.max_current_ma, s.max_current_ma);
    }
}
