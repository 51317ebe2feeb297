//! The learned slip detector: the per-frame features of [`features`](crate::perception::features)
//! into a small causal GRU (`models/slip.onnx`, trained by `models/train/train_slip.py`), run one
//! frame at a time with its hidden state carried from frame to frame. The model is tiny (about
//! 1 k weights), so a frame costs the feature extraction plus a few microseconds.

use super::{load_plan, ModelError, Plan};
use crate::perception::features::{SlipFeatures, FEATURES};
use crate::perception::{sigmoid, SlipDetector};
use crate::sensor::Frame;
use std::path::Path;
use tract_onnx::prelude::*;

/// Hidden size of the GRU the training script exports.
pub const HIDDEN: usize = 16;

pub struct LearnedSlip {
    plan: Plan,
    features: SlipFeatures,
    state: Tensor,
    fresh: bool,
}

impl LearnedSlip {
    /// Loads and optimises `path` (inputs `features` [1,1,12] and `state` [1,1,16]; outputs
    /// `logit` [1,1] and `next_state` [1,1,16]).
    pub fn load(path: &Path) -> Result<LearnedSlip, ModelError> {
        // One step on zeros checks the declared output shapes now, not at the first grasp.
        let check = |plan: &Plan, _| {
            let (_, next) = step(plan, &[0.0; FEATURES], &zero_state())?;
            match next.shape() {
                [1, 1, HIDDEN] => Ok(()),
                other => Err(TractError::msg(format!("next_state has shape {other:?}; expected [1, 1, {HIDDEN}]"))),
            }
        };
        let (plan, _) = load_plan(path, &[&[("features", &[1, 1, FEATURES]), ("state", &[1, 1, HIDDEN])]], check)?;
        Ok(LearnedSlip { plan, features: SlipFeatures::new(), state: zero_state(), fresh: true })
    }

    /// Carries `state` into the next [`step`](Self::step).
    pub fn set_state(&mut self, state: Tensor) {
        self.state = state;
    }

    /// One GRU step: the slip logit of this frame and the next hidden state.
    pub fn step(&self, features: &[f32; FEATURES]) -> TractResult<(f32, Tensor)> {
        step(&self.plan, features, &self.state)
    }
}

fn step(plan: &Plan, features: &[f32; FEATURES], state: &Tensor) -> TractResult<(f32, Tensor)> {
    let x = Tensor::from_shape(&[1, 1, FEATURES], features)?;
    let out = super::run(plan, tvec!(x.into(), state.clone().into()))?;
    let logit = super::logit_of(&out)?;
    let next = out.get(1).ok_or_else(|| TractError::msg("the model has no next_state output"))?;
    Ok((logit, next.clone().into_tensor()))
}

fn zero_state() -> Tensor {
    Tensor::zero::<f32>(&[1, 1, HIDDEN]).expect("a small zero tensor")
}

impl SlipDetector for LearnedSlip {
    fn name(&self) -> &'static str {
        "slip-gru"
    }

    /// The next frame becomes the untouched-gel reference of the features.
    fn reset(&mut self) {
        self.fresh = true;
        self.state = zero_state();
    }

    fn slip_probability(&mut self, frame: &Frame) -> f32 {
        if std::mem::replace(&mut self.fresh, false) {
            self.features.reset(frame);
        }
        let f = self.features.push(frame);
        match self.step(&f) {
            Ok((logit, next)) => {
                self.state = next;
                sigmoid(logit)
            }
            Err(e) => {
                tracing::error!("slip model failed on a frame: {e:#}");
                0.0
            }
        }
    }
}
