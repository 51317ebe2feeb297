//! The learned slip detector: the per-frame features of [`super::features`] into a small causal
//! GRU (`models/slip.onnx`, trained by `models/train/train_slip.py`), run through tract one frame
//! at a time with its hidden state carried from frame to frame. Loaded once; the model is tiny
//! (about 1 k weights), so a frame costs the feature extraction plus a few microseconds.

use super::features::{SlipFeatures, FEATURES};
use super::{logistic_free_sigmoid, SlipDetector};
use crate::sensor::Frame;
use std::path::Path;
use std::sync::Arc;
use tract_onnx::prelude::*;

/// Hidden size of the GRU the training script exports.
pub const HIDDEN: usize = 16;

type Plan = Arc<TypedRunnableModel<TypedModel>>;

pub struct LearnedSlip {
    plan: Plan,
    features: SlipFeatures,
    state: Tensor,
    fresh: bool,
}

#[derive(Debug, thiserror::Error)]
#[error("cannot load the slip model {path}: {why}")]
pub struct ModelError {
    pub path: String,
    pub why: String,
}

impl LearnedSlip {
    /// Loads and optimises `path` (inputs `features` [1,1,12] and `state` [1,1,16]; outputs
    /// `logit` [1,1] and `next_state` [1,1,16]).
    pub fn load(path: &Path) -> Result<LearnedSlip, ModelError> {
        let err = |e: TractError| ModelError { path: path.display().to_string(), why: format!("{e:#}") };
        let plan = tract_onnx::onnx()
            .model_for_path(path)
            .and_then(|m| m.with_input_fact(0, f32::fact([1, 1, FEATURES]).into()))
            .and_then(|m| m.with_input_fact(1, f32::fact([1, 1, HIDDEN]).into()))
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(err)?;
        let mut s =
            LearnedSlip { plan: Arc::new(plan), features: SlipFeatures::new(), state: zero_state(), fresh: true };
        // One step on zeros checks the declared output shapes now, not at the first grasp.
        let (_, next) = s.step(&[0.0; FEATURES]).map_err(err)?;
        if next.shape() != [1, 1, HIDDEN] {
            return Err(ModelError {
                path: path.display().to_string(),
                why: format!("next_state has shape {:?}", next.shape()),
            });
        }
        s.state = zero_state();
        Ok(s)
    }

    /// Carries `state` into the next [`step`](Self::step).
    pub fn set_state(&mut self, state: Tensor) {
        self.state = state;
    }

    /// One GRU step: the slip logit of this frame and the next hidden state.
    pub fn step(&self, features: &[f32; FEATURES]) -> TractResult<(f32, Tensor)> {
        let x = Tensor::from_shape(&[1, 1, FEATURES], features)?;
        let out = self.plan.run(tvec!(x.into(), self.state.clone().into()))?;
        let logit = *out[0].to_scalar::<f32>().or_else(|_| out[0].as_slice::<f32>().map(|s| &s[0]))?;
        Ok((logit, out[1].clone().into_tensor()))
    }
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
                logistic_free_sigmoid(logit)
            }
            Err(e) => {
                tracing::error!("slip model failed on a frame: {e:#}");
                0.0
            }
        }
    }
}
