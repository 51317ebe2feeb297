//! The learned slip detector: the per-frame features of [`features`](crate::perception::features)
//! into a small causal GRU (`models/slip.onnx`, trained by `models/train/train_slip.py`), run one
//! frame at a time with its hidden state carried from frame to frame. The model is tiny (a few
//! thousand weights): a frame costs little more than the feature extraction.
//!
//! A rating of [`SURE`] or more is sure of the slip in one frame (see
//! [`gate`](crate::perception::gate)), and so is one of [`NEARLY_SURE`] or more on a frame whose
//! own motion says slip as the baseline's cues do (the markers' common motion or the imprint's
//! motion over them at the baseline's 0.5 levels): the first frame of a slide on the simulated
//! gel is rated so in most grasps. `models/MODEL_CARD.md` has what each costs on the real
//! recordings held out by object.
//!
//! The file may hold one GRU or several run side by side (`train_slip.py --seeds`, whose `logit`
//! is the logit of their mean probability); to the service both are one model whose `state` is
//! as wide as the file declares.

use super::{load_parsed, parse, ModelError, Plan, Signature};
use crate::perception::features::{SlipFeatures, FEATURES, NAMES};
use crate::perception::{sigmoid, SlipDetector};
use crate::sensor::Frame;
use std::path::Path;
use std::sync::Arc;
use tract_onnx::prelude::*;

/// A GRU rating this detector is sure of in one frame; `models/slip_gate.json` says the same
/// to the training (`gru_sure`).
pub const SURE: f32 = 0.85;
/// A GRU rating this detector is sure of on a frame whose own motion features say slip
/// ([`motion_says_slip`]); `models/slip_gate.json`'s `gru_nearly_sure`.
pub const NEARLY_SURE: f32 = 0.75;

/// The features say slip on their own: the markers' common motion or the imprint's motion over
/// them (px/frame) at the levels the slip baseline rates 0.5 (`slip_motion_px` in
/// `models/slip_gate.json`).
pub fn motion_says_slip(features: &[f32; FEATURES]) -> bool {
    use crate::perception::baseline::{IMPRINT_SLIP_PX, MARKER_SLIP_PX};
    features[COMMON_MOTION] >= MARKER_SLIP_PX || features[IMPRINT_MOTION] >= IMPRINT_SLIP_PX
}

/// Where [`motion_says_slip`] finds its features in the vector.
const COMMON_MOTION: usize = 2;
const IMPRINT_MOTION: usize = 12;

pub struct LearnedSlip {
    pub(super) plan: Plan,
    features: SlipFeatures,
    /// The `features` input and the GRU's hidden `state`, allocated at load: every step refills
    /// the one and copies `next_state` into the other.
    pub(super) input: Arc<Tensor>,
    pub(super) state: Arc<Tensor>,
    /// How many of the features the model reads (the first ones of [`NAMES`]).
    inputs: usize,
    fresh: bool,
    /// The last frame's features said slip on their own ([`motion_says_slip`]).
    moved: bool,
}

/// How many features `model` (the ONNX file `path`) reads: its `features` input, [1, 1, n],
/// n at most [`FEATURES`]. A model trained before a feature was added reads the first n.
fn declared_features(model: &InferenceModel, path: &Path) -> Result<usize, ModelError> {
    let shape = model
        .input_fact(0)
        .map_err(|e| ModelError::new(path, format!("{e:#}")))?
        .shape
        .as_concrete_finite()
        .map_err(|e| ModelError::new(path, format!("{e:#}")))?;
    match shape.as_deref() {
        Some(&[1, 1, n]) if (1..=FEATURES).contains(&n) => Ok(n),
        other => Err(ModelError::new(
            path,
            format!(
                "its first input is declared as {other:?}; expected the GRU's `features`, shape [1, 1, n] \
                 with n at most {FEATURES} (the features this service computes: {})",
                NAMES.join(", ")
            ),
        )),
    }
}

/// The width of the `state` input that `model` (the ONNX file `path`) declares ([1, 1, width]).
fn declared_state_width(model: &InferenceModel, path: &Path) -> Result<usize, ModelError> {
    let shape = match model.input_fact(1) {
        Ok(fact) => fact.shape.as_concrete_finite().map_err(|e| ModelError::new(path, format!("{e:#}")))?,
        Err(_) => return Err(ModelError::new(path, "it has no second input, the GRU's `state` [1, 1, width]")),
    };
    match shape.as_deref() {
        Some(&[1, 1, width]) if width > 0 => Ok(width),
        other => Err(ModelError::new(
            path,
            format!("its second input is declared as {other:?}; expected the GRU's `state`, shape [1, 1, width]"),
        )),
    }
}

impl LearnedSlip {
    /// Loads and optimises `path` (inputs `features` [1,1,N], N ≤ [`FEATURES`], and `state`
    /// [1,1,W], N and W as the file declares; outputs `logit` [1,1] and `next_state` [1,1,W]).
    pub fn load(path: &Path) -> Result<LearnedSlip, ModelError> {
        let model = parse(path)?;
        let width = declared_state_width(&model, path)?;
        let inputs = declared_features(&model, path)?;
        let zeros = |shape: &[usize]| Tensor::zero::<f32>(shape).map(Arc::new).map_err(|e| ModelError::new(path, e));
        let (input, state) = (zeros(&[1, 1, inputs])?, zeros(&[1, 1, width])?);
        // One step on zeros checks the declared output shapes now, not at the first grasp.
        let check = |plan: &Plan, _| run_step(plan, &input, &state).map(drop);
        let signature: Signature = &[("features", &[1, 1, inputs]), ("state", &[1, 1, width])];
        let (plan, _) = load_parsed(model, path, &[signature], check)?;
        Ok(LearnedSlip { plan, features: SlipFeatures::new(), input, state, inputs, fresh: true, moved: false })
    }

    /// How many features the model reads: the first ones of [`NAMES`].
    pub fn inputs(&self) -> usize {
        self.inputs
    }

    /// One GRU step on `features` (at least [`inputs`](Self::inputs) of them; the model reads the
    /// first ones): this frame's slip logit. The hidden state moves on.
    pub fn step(&mut self, features: &[f32]) -> TractResult<f32> {
        let Some(read) = features.get(..self.inputs) else {
            return Err(TractError::msg(format!("{} features given; the model reads {}", features.len(), self.inputs)));
        };
        // Both are unique again after every run, so neither copies.
        Arc::make_mut(&mut self.input).as_slice_mut::<f32>()?.copy_from_slice(read);
        let (logit, next) = run_step(&self.plan, &self.input, &self.state)?;
        Arc::make_mut(&mut self.state).as_slice_mut::<f32>()?.copy_from_slice(next.as_slice::<f32>()?);
        Ok(logit)
    }

    /// The hidden state the next step starts from.
    pub fn state(&self) -> &[f32] {
        self.state.as_slice::<f32>().expect("an f32 state")
    }
}

/// Runs the GRU once: the logit and the `next_state` output (checked to be as wide as `state`).
fn run_step(plan: &Plan, input: &Arc<Tensor>, state: &Arc<Tensor>) -> TractResult<(f32, TValue)> {
    let mut out = super::run(plan, tvec!(TValue::Const(Arc::clone(input)), TValue::Const(Arc::clone(state))))?;
    let logit = super::logit_of(&out)?;
    if out.len() < 2 {
        return Err(TractError::msg("the model has no next_state output"));
    }
    let next = out.swap_remove(1);
    if next.shape() == state.shape() {
        Ok((logit, next))
    } else {
        Err(TractError::msg(format!(
            "next_state has shape {:?}; expected {:?}, as `state`",
            next.shape(),
            state.shape()
        )))
    }
}

impl SlipDetector for LearnedSlip {
    fn name(&self) -> &'static str {
        "slip-gru"
    }

    /// The next frame becomes the untouched-gel reference of the features.
    fn warm_up(&mut self) {
        if let Err(e) = run_step(&self.plan, &self.input, &self.state) {
            tracing::error!("slip GRU failed on its last input: {e:#}");
        }
    }

    /// Sure at [`SURE`], or at [`NEARLY_SURE`] where the last frame's features said slip.
    fn is_sure(&self, slip: f32) -> bool {
        slip >= SURE || (slip >= NEARLY_SURE && self.moved)
    }

    fn reset(&mut self) {
        self.fresh = true;
        self.moved = false;
        Arc::make_mut(&mut self.state).as_slice_mut::<f32>().expect("an f32 state").fill(0.0);
    }

    fn slip_probability(&mut self, frame: &Frame) -> f32 {
        if std::mem::replace(&mut self.fresh, false) {
            self.features.reset(frame);
        }
        let f = self.features.push(frame);
        self.moved = motion_says_slip(&f);
        match self.step(&f) {
            Ok(logit) => sigmoid(logit),
            Err(e) => {
                tracing::error!("slip model failed on a frame: {e:#}");
                0.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_motion_rule_reads_the_features_it_names() {
        assert_eq!((NAMES[COMMON_MOTION], NAMES[IMPRINT_MOTION]), ("common_motion", "imprint_motion"));
        let mut f = [0.0; FEATURES];
        assert!(!motion_says_slip(&f));
        f[COMMON_MOTION] = 0.35;
        assert!(motion_says_slip(&f), "the markers at the baseline's 0.5 level");
        f[COMMON_MOTION] = 0.34;
        f[IMPRINT_MOTION] = 0.6;
        assert!(motion_says_slip(&f), "the imprint at the baseline's 0.5 level");
        f[IMPRINT_MOTION] = 0.59;
        assert!(!motion_says_slip(&f));
    }
}
