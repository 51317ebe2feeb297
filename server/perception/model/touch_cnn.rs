//! The learned touch detector: a small CNN (`models/touch.onnx`, trained by
//! `models/train/train_touch.py`) on the frame's 5×5 block means (48×64, per channel, 0–1, see
//! [`block_mean`](crate::perception::preprocess::block_mean)), one logit out. Two interfaces,
//! told apart by the file's inputs:
//!
//! - `image` alone: the frame is rated on its own, no reference needed;
//! - `image` and `reference`: the frame against the untouched gel taken at Start (the block
//!   means of the reference, the same preprocessing), as the baseline compares.

use super::{load_plan, run_logit, ModelError, Plan, Signature};
use crate::perception::preprocess::{block_grid, block_mean};
use crate::perception::{sigmoid, TouchDetector};
use crate::sensor::{Frame, FRAME_HEIGHT, FRAME_WIDTH};
use std::path::Path;
use std::sync::Arc;
use tract_onnx::prelude::*;

/// Side of the pixel blocks the model sees, px.
pub const TOUCH_BLOCK: usize = 5;

pub struct LearnedTouch {
    pub(super) plan: Plan,
    /// The `image` input, allocated at load and refilled in place every frame.
    image: Arc<Tensor>,
    /// The `reference` input of a model that has one, and whether a reference was set yet.
    reference: Option<(Arc<Tensor>, bool)>,
}

impl LearnedTouch {
    /// Loads and optimises `path` (inputs `image`, or `image` and `reference`, each [1,3,48,64];
    /// output `logit` [1,1]) and runs it once on blank images to check the output.
    pub fn load(path: &Path) -> Result<LearnedTouch, ModelError> {
        let (rows, cols) =
            block_grid(FRAME_WIDTH, FRAME_HEIGHT, TOUCH_BLOCK).expect("the working frame is whole 5×5 blocks");
        let shape = [1, 3, rows, cols];
        let zeros = || Tensor::zero::<f32>(&shape).map(Arc::new).map_err(|e| ModelError::new(path, e));
        let (image, reference) = (zeros()?, zeros()?);
        let signatures: [Signature; 2] = [&[("image", &shape)], &[("image", &shape), ("reference", &shape)]];
        let (plan, which) = load_plan(path, &signatures, |plan, which| {
            let inputs: &[&Arc<Tensor>] = if which == 0 { &[&image] } else { &[&image, &reference] };
            run_logit(plan, inputs).map(drop)
        })?;
        Ok(LearnedTouch { plan, image, reference: (which == 1).then_some((reference, false)) })
    }

    /// The touch logit of `frame`.
    pub fn logit(&mut self, frame: &Frame) -> TractResult<f32> {
        // Unique again after every run, so this does not copy.
        block_mean(frame, TOUCH_BLOCK, Arc::make_mut(&mut self.image).as_slice_mut::<f32>()?)?;
        self.run()
    }

    fn run(&self) -> TractResult<f32> {
        run_logit(&self.plan, &self.inputs())
    }

    /// The model's inputs: the image, and the reference if the file has one.
    pub(super) fn inputs(&self) -> TVec<&Arc<Tensor>> {
        match &self.reference {
            None => tvec![&self.image],
            Some((reference, _)) => tvec![&self.image, reference],
        }
    }
}

impl TouchDetector for LearnedTouch {
    fn name(&self) -> &'static str {
        "touch-cnn"
    }

    fn needs_reference(&self) -> bool {
        self.reference.is_some()
    }

    /// Kept for a model with a `reference` input; a single-frame model has nothing to remember.
    fn set_reference(&mut self, frame: &Frame) {
        let Some((reference, set)) = &mut self.reference else { return };
        let filled = Arc::make_mut(reference)
            .as_slice_mut::<f32>()
            .map_err(|e| e.to_string())
            .and_then(|r| block_mean(frame, TOUCH_BLOCK, r).map_err(|e| e.to_string()));
        *set = filled.is_ok();
        if let Err(e) = filled {
            tracing::error!("touch model: cannot take the reference: {e}");
        }
    }

    fn warm_up(&mut self) {
        if let Err(e) = self.run() {
            tracing::error!("touch model failed on a blank image: {e:#}");
        }
    }

    fn touch_probability(&mut self, frame: &Frame) -> f32 {
        // Against no reference yet (before the first Start) there is nothing to compare: no touch,
        // as the baseline says.
        if matches!(self.reference, Some((_, false))) {
            return 0.0;
        }
        match self.logit(frame) {
            Ok(logit) => sigmoid(logit),
            Err(e) => {
                tracing::error!("touch model failed on a frame: {e:#}");
                0.0
            }
        }
    }
}
