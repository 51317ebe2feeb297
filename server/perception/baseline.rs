//! Non-learned detectors: the fallback when no model is loaded and the comparison row for models.
//!
//! - [`DiffTouch`]: the share of the image whose colour differs from the untouched reference (the
//!   GelSight's contact shows mostly as colour, the LEDs lighting the slopes, less as brightness).
//! - [`MarkerFlowSlip`]: finds the dark marker dots, matches them to the previous frame and rates
//!   the common (translational) part of their motion. Pressing moves markers radially, which
//!   cancels out; sliding drags them together, which does not.
//!
//! Both keep their buffers between frames: the per-frame path does not allocate.

use super::{logistic, SlipDetector, TouchDetector};
use crate::sensor::Frame;

/// Sampling stride of the touch detector, px.
const TOUCH_STRIDE: u32 = 4;
/// A sample counts as changed when a colour channel differs by more than this.
const TOUCH_DELTA: i16 = 15;

/// Touch from the fraction of changed pixels against the reference.
pub struct DiffTouch {
    reference: Vec<[u8; 3]>,
    width: u32,
    height: u32,
}

impl DiffTouch {
    pub fn new() -> DiffTouch {
        DiffTouch { reference: Vec::new(), width: 0, height: 0 }
    }

    fn samples(frame: &Frame) -> impl Iterator<Item = [u8; 3]> + '_ {
        (0..frame.height / TOUCH_STRIDE).flat_map(move |j| {
            (0..frame.width / TOUCH_STRIDE).map(move |i| frame.pixel(i * TOUCH_STRIDE, j * TOUCH_STRIDE))
        })
    }

    /// Fraction (0–1) of samples that changed against the reference.
    pub fn changed_fraction(&self, frame: &Frame) -> f32 {
        if frame.width != self.width || frame.height != self.height || self.reference.is_empty() {
            return 0.0;
        }
        let changed = Self::samples(frame)
            .zip(self.reference.iter())
            .filter(|(now, then)| (0..3).any(|k| (now[k] as i16 - then[k] as i16).abs() > TOUCH_DELTA))
            .count();
        changed as f32 / self.reference.len() as f32
    }
}

impl Default for DiffTouch {
    fn default() -> Self {
        Self::new()
    }
}

impl TouchDetector for DiffTouch {
    fn name(&self) -> &'static str {
        "diff-baseline"
    }

    fn needs_reference(&self) -> bool {
        true
    }

    fn set_reference(&mut self, reference: &Frame) {
        self.reference.clear();
        self.reference.extend(Self::samples(reference));
        self.width = reference.width;
        self.height = reference.height;
    }

    fn touch_probability(&mut self, frame: &Frame) -> f32 {
        logistic(self.changed_fraction(frame), DIFF_TOUCH_CENTRE, DIFF_TOUCH_WIDTH)
    }
}

/// The changed share of the image at touch probability 0.5: about 1 % is a light touch (a 15 px
/// contact patch). The training's contact gate works on this share (`models/slip_gate.json`).
pub const DIFF_TOUCH_CENTRE: f32 = 0.012;
/// How sharply the touch probability rises around [`DIFF_TOUCH_CENTRE`].
pub const DIFF_TOUCH_WIDTH: f32 = 0.003;

/// Marker pixels are darker than this luma.
const MARKER_LUMA: u8 = 50;
const MIN_MARKER_AREA: u32 = 8;
const MAX_MARKER_AREA: u32 = 400;
/// A marker moves less than this between two frames, px.
const MAX_MATCH_PX: f32 = 8.0;
/// Motion below this is noise, px/frame.
const MOVING_PX: f32 = 0.2;

/// Slip from the common motion of the marker dots between consecutive frames.
/// Finds the dark marker dots of a frame (flood fill of pixels darker than [`MARKER_LUMA`],
/// darkness-weighted centroids); keeps its buffers between frames.
pub struct MarkerFinder {
    mask: Vec<bool>,
    stack: Vec<u32>,
    found: Vec<[f32; 2]>,
}

impl Default for MarkerFinder {
    fn default() -> Self {
        Self::new()
    }
}

impl MarkerFinder {
    pub fn new() -> MarkerFinder {
        MarkerFinder { mask: Vec::new(), stack: Vec::with_capacity(1024), found: Vec::with_capacity(256) }
    }

    /// The marker centroids of `frame`, px.
    pub fn find(&mut self, frame: &Frame) -> &[[f32; 2]] {
        let (w, h) = (frame.width, frame.height);
        self.mask.clear();
        crate::frame_arena::reserve_lasting(&mut self.mask, (w * h) as usize);
        self.mask.extend((0..w * h).map(|i| frame.luma(i % w, i / w) < MARKER_LUMA));
        self.found.clear();
        for start in 0..(w * h) {
            if !self.mask[start as usize] {
                continue;
            }
            // Flood fill one dark blob, weighting pixels by how dark they are.
            self.mask[start as usize] = false;
            self.stack.clear();
            self.stack.push(start);
            let (mut area, mut sw, mut sx, mut sy) = (0u32, 0f32, 0f32, 0f32);
            while let Some(p) = self.stack.pop() {
                let (x, y) = (p % w, p / w);
                let weight = (MARKER_LUMA - frame.luma(x, y)) as f32 + 1.0;
                area += 1;
                sw += weight;
                sx += weight * x as f32;
                sy += weight * y as f32;
                let neighbours = [
                    (x > 0).then(|| p - 1),
                    (x + 1 < w).then(|| p + 1),
                    (y > 0).then(|| p - w),
                    (y + 1 < h).then(|| p + w),
                ];
                for q in neighbours.into_iter().flatten() {
                    if self.mask[q as usize] {
                        self.mask[q as usize] = false;
                        self.stack.push(q);
                    }
                }
            }
            if (MIN_MARKER_AREA..=MAX_MARKER_AREA).contains(&area) && self.found.len() < self.found.capacity() {
                self.found.push([sx / sw, sy / sw]);
            }
        }
        &self.found
    }
}

pub struct MarkerFlowSlip {
    finder: MarkerFinder,
    previous: Vec<[f32; 2]>,
    current: Vec<[f32; 2]>,
    /// Last frame's score, px/frame.
    pub last_score: f32,
}

impl MarkerFlowSlip {
    pub fn new() -> MarkerFlowSlip {
        MarkerFlowSlip {
            finder: MarkerFinder::new(),
            previous: Vec::with_capacity(256),
            current: Vec::with_capacity(256),
            last_score: 0.0,
        }
    }

    /// Finds marker centroids in `frame` into `self.current`.
    fn find_markers(&mut self, frame: &Frame) {
        self.current.clear();
        self.current.extend_from_slice(self.finder.find(frame));
    }

    /// Magnitude of the mean displacement of the markers that moved, px/frame.
    fn common_motion(&self) -> f32 {
        let (mut sum, mut moving) = ([0f32; 2], 0u32);
        for c in &self.current {
            let nearest = self
                .previous
                .iter()
                .map(|p| [c[0] - p[0], c[1] - p[1]])
                .min_by(|a, b| (a[0].hypot(a[1])).total_cmp(&b[0].hypot(b[1])));
            if let Some(d) = nearest {
                let len = d[0].hypot(d[1]);
                if (MOVING_PX..=MAX_MATCH_PX).contains(&len) {
                    sum[0] += d[0];
                    sum[1] += d[1];
                    moving += 1;
                }
            }
        }
        // At least four movers to call it a field: a lone marker jumping is noise.
        if moving < 4 {
            return 0.0;
        }
        sum[0].hypot(sum[1]) / moving as f32
    }
}

impl Default for MarkerFlowSlip {
    fn default() -> Self {
        Self::new()
    }
}

impl SlipDetector for MarkerFlowSlip {
    fn name(&self) -> &'static str {
        "marker-flow-baseline"
    }

    fn reset(&mut self) {
        self.previous.clear();
        self.last_score = 0.0;
    }

    fn slip_probability(&mut self, frame: &Frame) -> f32 {
        self.find_markers(frame);
        self.last_score = if self.previous.is_empty() { 0.0 } else { self.common_motion() };
        std::mem::swap(&mut self.previous, &mut self.current);
        logistic(self.last_score, 0.35, 0.08)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::physics::ContactState;

    fn frames(states: &[ContactState]) -> Vec<Frame> {
        crate::sim::gel::rendered_frames(states)
    }

    fn pressed(n: f64) -> ContactState {
        ContactState { normal_n: n, stick_ratio: 1.0, ..Default::default() }
    }

    #[test]
    fn finds_every_marker_of_the_untouched_gel() {
        let f = frames(&[ContactState::default()]);
        let mut s = MarkerFlowSlip::new();
        s.find_markers(&f[0]);
        assert_eq!(s.current.len(), 80, "the 8×10 grid");
    }

    #[test]
    fn touch_fires_on_contact_only() {
        let f = frames(&[ContactState::default(), ContactState::default(), pressed(0.05), pressed(1.2)]);
        let mut t = DiffTouch::new();
        t.set_reference(&f[0]);
        assert!(t.touch_probability(&f[1]) < 0.1, "noise alone is no touch");
        assert!(t.touch_probability(&f[3]) > 0.9, "a 1.2 N press is a touch");
    }

    #[test]
    fn pressing_harder_is_not_slip() {
        let states: Vec<_> = (0..20).map(|i| pressed(1.0 + i as f64 * 0.5)).collect();
        let mut s = MarkerFlowSlip::new();
        let worst = frames(&states).iter().map(|f| s.slip_probability(f)).fold(0f32, f32::max);
        assert!(worst < 0.2, "radial marker motion from pressing rated {worst}");
    }

    #[test]
    fn sliding_is_slip() {
        let states: Vec<_> = (0..20)
            .map(|i| ContactState {
                normal_n: 4.0,
                shear_n: 1.9,
                stick_ratio: 0.0,
                slipping: true,
                slip_disp_m: i as f64 * 0.0008 / 2.3,
            })
            .collect();
        let mut s = MarkerFlowSlip::new();
        let probs: Vec<f32> = frames(&states).iter().map(|f| s.slip_probability(f)).collect();
        let firing = probs.iter().filter(|p| **p > 0.5).count();
        assert!(firing >= 15, "slip rated {probs:?} {:?}", s.last_score);
    }

    #[test]
    fn the_per_frame_path_allocates_nothing() {
        use crate::alloc_count::allocations;
        use crate::perception::features::SlipFeatures;
        // Untouched, pressed, then sliding: every branch of the trackers runs.
        let mut states = vec![ContactState::default(); 3];
        states.extend((0..5).map(|i| pressed(0.5 + i as f64)));
        states.extend((0..12).map(|i| ContactState {
            normal_n: 4.0,
            shear_n: 1.9,
            stick_ratio: 0.0,
            slipping: true,
            slip_disp_m: i as f64 * 0.0008 / 2.3,
        }));
        let f = frames(&states);
        let (mut touch, mut slip, mut features) = (DiffTouch::new(), MarkerFlowSlip::new(), SlipFeatures::new());
        // A first pass sizes the buffers; the second, a new grasp, must find them big enough.
        for pass in 0..2 {
            touch.set_reference(&f[0]);
            slip.reset();
            features.reset(&f[0]);
            for (i, frame) in f.iter().enumerate() {
                let (_, n) = allocations(|| {
                    (touch.touch_probability(frame), slip.slip_probability(frame), features.push(frame))
                });
                assert!(pass == 0 || n == 0, "frame {i} of a second grasp: {n} allocations");
            }
        }
    }
}
