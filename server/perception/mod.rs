//! Perception: frames in, probabilities and events out. Pure — no I/O, no clocks — so the same
//! code runs live on the rating thread and offline over recordings.
//!
//! Detectors sit behind two small traits so learned models can join or replace the non-learned
//! baselines of [`baseline`] without the control thread noticing.

pub mod baseline;
pub mod detector_set;
pub mod features;
pub mod gate;
pub mod model;
pub mod preprocess;
pub mod rating;

pub use crate::provenance::{ModelFile, Provenance};
use crate::sensor::Frame;
pub use detector_set::{Config, DetectorChoice, DetectorSet};
pub use gate::{Gates, Hysteresis, SlipEvents};

/// Decides contact in a frame, against a no-contact reference image where the detector needs one.
pub trait TouchDetector: Send {
    fn name(&self) -> &'static str;
    /// Whether the detector compares with the untouched gel of [`set_reference`](Self::set_reference);
    /// one that rates each frame on its own ignores the reference.
    fn needs_reference(&self) -> bool;
    /// The gel as it looks untouched; called at the start of each grasp.
    fn set_reference(&mut self, reference: &Frame);
    /// Probability (0–1) that something touches the gel in `frame`.
    fn touch_probability(&mut self, frame: &Frame) -> f32;
    /// Runs what rating a frame runs, once, on the calling thread, so that thread-local state
    /// made on first use (tract's scratch space) is made here and not in the first frame's
    /// time. Rates nothing and changes nothing a rating depends on. The learned detectors
    /// override it.
    fn warm_up(&mut self) {}
}

/// Sees frames one by one, in order, and rates each for slip. It may keep a window of past
/// frames; it never sees future ones.
pub trait SlipDetector: Send {
    fn name(&self) -> &'static str;
    /// Forget all history (a new grasp starts).
    fn reset(&mut self);
    /// Probability (0–1) that the object slips at `frame`.
    fn slip_probability(&mut self, frame: &Frame) -> f32;
    /// Whether the detector is sure, from this one frame, of the slip it has just rated at
    /// `slip` (the last [`slip_probability`](Self::slip_probability)): then, at or above the
    /// grasp's threshold, on a frame whose touch rating is at or above the touch threshold, the
    /// slip gate turns on at once, without waiting for a second frame.
    /// False by default: the gate's [`SLIP`](gate::SLIP) rule alone.
    fn is_sure(&self, _slip: f32) -> bool {
        false
    }
    /// As [`TouchDetector::warm_up`].
    fn warm_up(&mut self) {}
}

/// One frame as the detectors rated it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Ratings {
    /// Probability that something touches the gel.
    pub touch: f32,
    /// Probability that the object slips.
    pub slip: f32,
    /// The slip detector is sure of `slip` from this frame alone (see [`SlipDetector::is_sure`]).
    pub slip_sure: bool,
}

/// The perception result of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Percept {
    pub touch: f32,
    pub slip: f32,
    pub in_contact: bool,
    /// Slip is going on (debounced).
    pub slipping: bool,
    /// The slip detector was sure of this frame's slip, at or above the threshold (see [`gate`]).
    pub sure: bool,
}

/// The touch and slip detectors: frames in, probabilities out, with the history a slip
/// detector keeps. What turns the probabilities into decisions is [`Gates`].
pub struct Detectors {
    touch: Box<dyn TouchDetector>,
    slip: Box<dyn SlipDetector>,
}

impl Detectors {
    /// Names of the detectors in use, for telemetry.
    pub fn names(&self) -> (&'static str, &'static str) {
        (self.touch.name(), self.slip.name())
    }

    /// Starts a new grasp with `reference` as the untouched gel.
    pub fn reset(&mut self, reference: &Frame) {
        self.touch.set_reference(reference);
        self.slip.reset();
    }

    /// Frames resume after a sensor gap: motion across the gap means nothing, so the slip history
    /// starts over; the untouched-gel reference stays.
    pub fn resume_after_gap(&mut self) {
        self.slip.reset();
    }

    /// Prepares the calling thread to rate frames: call it once on the thread
    /// that will call [`rate`](Self::rate) (see [`TouchDetector::warm_up`]).
    pub fn warm_up(&mut self) {
        self.touch.warm_up();
        self.slip.warm_up();
    }

    /// Touch and slip probability of one frame, and whether the slip detector is sure of it.
    pub fn rate(&mut self, frame: &Frame) -> Ratings {
        let touch = self.touch.touch_probability(frame);
        let slip = self.slip.slip_probability(frame);
        Ratings { touch, slip, slip_sure: self.slip.is_sure(slip) }
    }
}

/// Makes room in `v` for `len` values, once: a detector sizes its frame-sized buffers on its
/// first frame and keeps them, so that the frames after it allocate nothing.
pub(crate) fn reserve<T>(v: &mut Vec<T>, len: usize) {
    v.reserve_exact(len.saturating_sub(v.len()));
}

/// Touch and slip detectors with the debouncing that turns their probabilities into decisions,
/// rated and decided in one call: the offline evaluations use it. The control thread holds the
/// two parts apart, the detectors on their own thread (see [`rating`]).
pub struct Perception {
    detectors: Detectors,
    gates: Gates,
    provenance: Provenance,
}

impl Perception {
    pub fn new(touch: Box<dyn TouchDetector>, slip: Box<dyn SlipDetector>) -> Perception {
        let gates = Gates::default();
        let provenance = Provenance { touch: touch.name().into(), slip: slip.name().into(), ..Provenance::default() };
        Perception { detectors: Detectors { touch, slip }, gates, provenance }
    }

    /// The same detectors, saying which set and files they are (see [`DetectorSet::build`]).
    pub fn judged_by(self, provenance: Provenance) -> Perception {
        Perception { provenance, ..self }
    }

    /// Which detectors and model files these are.
    pub fn provenance(&self) -> &Provenance {
        &self.provenance
    }

    /// The non-learned baselines.
    pub fn baseline() -> Perception {
        let p = Perception::new(Box::new(baseline::DiffTouch::new()), Box::new(baseline::MarkerFlowSlip::new()));
        let provenance = Provenance { set: DetectorSet::Baseline.name().into(), ..p.provenance.clone() };
        p.judged_by(provenance)
    }

    /// The detectors and the gates, to be run apart.
    pub fn into_parts(self) -> (Detectors, Gates) {
        (self.detectors, self.gates)
    }

    /// Names of the detectors in use, for telemetry.
    pub fn names(&self) -> (&'static str, &'static str) {
        self.detectors.names()
    }

    /// Starts a new grasp with `reference` as the untouched gel.
    pub fn reset(&mut self, reference: &Frame) {
        self.detectors.reset(reference);
        self.gates.reset();
    }

    /// Whether the touch detector needs an untouched reference (see [`Perception::reset`]).
    pub fn touch_needs_reference(&self) -> bool {
        self.detectors.touch.needs_reference()
    }

    /// The touch probability of a single frame against the reference (no gating, no history).
    pub fn touch_probability(&mut self, frame: &Frame) -> f32 {
        self.detectors.touch.touch_probability(frame)
    }

    /// Frames resume after a sensor gap: motion across the gap means nothing, so the slip history
    /// starts over; the untouched-gel reference and the contact decision stay.
    pub fn resume_after_gap(&mut self) {
        self.detectors.resume_after_gap();
        self.gates.reset_slip();
    }

    /// As [`Detectors::warm_up`].
    pub fn warm_up(&mut self) {
        self.detectors.warm_up();
    }

    /// Rates one frame and decides. Slip is only reported while in contact.
    pub fn process(&mut self, frame: &Frame, touch_threshold: f32, slip_threshold: f32) -> Percept {
        let ratings = self.detectors.rate(frame);
        self.gates.decide(ratings, touch_threshold, slip_threshold)
    }
}

/// The logistic sigmoid of a logit.
pub(crate) fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// Maps a raw score to 0–1 around `centre` with a given `width` (logistic).
pub(crate) fn logistic(x: f32, centre: f32, width: f32) -> f32 {
    1.0 / (1.0 + (-(x - centre) / width).exp())
}
