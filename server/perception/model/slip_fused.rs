//! The fused slip detector: the mean of the feature GRU's and the clip transformer's
//! probabilities, frame by frame. Both see every frame, each with its own history. Where the GRU
//! is sure of a frame (see [`LearnedSlip`]'s `is_sure`), its rating is the detector's, and the
//! detector is sure of the frame too: the clip transformer, which rates the first frames of a
//! slide low and does not see a cylinder slide along its axis at all, does not hold up a slip the
//! GRU has no doubt of. On such a frame the clip transformer's window takes the frame but the
//! transformer does not run.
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
    /// The GRU's rating of the last frame.
    last_gru: f32,
}

impl FusedSlip {
    pub fn new(gru: LearnedSlip, clip: WindowSlip) -> FusedSlip {
        FusedSlip { gru, clip, last_gru: 0.0 }
    }

    /// A frame's rating from its GRU's and its clip transformer's: the GRU's where the GRU is
    /// sure of it, the mean elsewhere.
    pub fn rate(gru: f32, gru_sure: bool, clip: f32) -> f32 {
        if gru_sure {
            gru
        } else {
            0.5 * (gru + clip)
        }
    }
}

impl SlipDetector for FusedSlip {
    fn name(&self) -> &'static str {
        "slip-fused"
    }

    fn reset(&mut self) {
        self.gru.reset();
        self.clip.reset();
        self.last_gru = 0.0;
    }

    fn is_sure(&self, _slip: f32) -> bool {
        self.gru.is_sure(self.last_gru)
    }

    fn warm_up(&mut self) {
        self.gru.warm_up();
        self.clip.warm_up();
    }

    fn slip_probability(&mut self, frame: &Frame) -> f32 {
        self.last_gru = self.gru.slip_probability(frame);
        if self.gru.is_sure(self.last_gru) {
            // The clip transformer's rating would not change this one: its window takes the
            // frame, and its run (the larger part of the rating's time) is skipped, so a slip
            // the GRU is sure of is decided sooner.
            self.clip.take(frame);
            return self.last_gru;
        }
        FusedSlip::rate(self.last_gru, false, self.clip.slip_probability(frame))
    }
}
