//! The fused slip detector: the mean of the feature GRU's and the clip transformer's
//! probabilities, frame by frame. Both see every frame, each with its own history.
//!
//! Why the mean: of the fusions cross-validated on the same object-held-out folds
//! (`models/train/fuse_slip.py`), it was chosen; `models/EXPERIMENTS.md` has the figures and
//! `models/MODEL_CARD.md` how little they say with 150 grasps.

use super::{LearnedSlip, WindowSlip};
use crate::perception::SlipDetector;
use crate::sensor::Frame;

pub struct FusedSlip {
    gru: LearnedSlip,
    clip: WindowSlip,
}

impl FusedSlip {
    pub fn new(gru: LearnedSlip, clip: WindowSlip) -> FusedSlip {
        FusedSlip { gru, clip }
    }
}

impl SlipDetector for FusedSlip {
    fn name(&self) -> &'static str {
        "slip-fused"
    }

    fn reset(&mut self) {
        self.gru.reset();
        self.clip.reset();
    }

    fn warm_up(&mut self) {
        self.gru.warm_up();
        self.clip.warm_up();
    }

    fn slip_probability(&mut self, frame: &Frame) -> f32 {
        0.5 * (self.gru.slip_probability(frame) + self.clip.slip_probability(frame))
    }
}
