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
        super::reserve(&mut self.mask, (w * h) as usize);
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
    imprint: ImprintTracker,
    /// Last frame's marker score: the markers' common motion, px/frame.
    pub last_score: f32,
    /// Last frame's imprint score: the object's imprint moving over the markers, px/frame.
    pub last_imprint: f32,
}

impl MarkerFlowSlip {
    pub fn new() -> MarkerFlowSlip {
        MarkerFlowSlip {
            finder: MarkerFinder::new(),
            previous: Vec::with_capacity(256),
            current: Vec::with_capacity(256),
            imprint: ImprintTracker::default(),
            last_score: 0.0,
            last_imprint: 0.0,
        }
    }

    /// Finds marker centroids in `frame` into `self.current`.
    fn find_markers(&mut self, frame: &Frame) {
        self.current.clear();
        self.current.extend_from_slice(self.finder.find(frame));
    }

    /// The mean displacement of the markers that moved, px/frame.
    fn common_motion_vector(&self) -> [f32; 2] {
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
            return [0.0, 0.0];
        }
        [sum[0] / moving as f32, sum[1] / moving as f32]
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
        self.imprint.reset();
        self.last_score = 0.0;
        self.last_imprint = 0.0;
    }

    fn slip_probability(&mut self, frame: &Frame) -> f32 {
        self.find_markers(frame);
        let (markers, imprint) = if self.previous.is_empty() {
            self.imprint.push(frame);
            ([0.0, 0.0], None)
        } else {
            (self.common_motion_vector(), self.imprint.push(frame))
        };
        self.last_score = markers[0].hypot(markers[1]);
        self.last_imprint = imprint.map_or(0.0, |[x, y]| (x - markers[0]).hypot(y - markers[1]));
        std::mem::swap(&mut self.previous, &mut self.current);
        logistic(self.last_score, MARKER_SLIP_PX, 0.08).max(logistic(self.last_imprint, IMPRINT_SLIP_PX, 0.1))
    }

    fn is_sure(&self, slip: f32) -> bool {
        slip >= SURE
    }
}

/// The markers' common motion rated as slip with probability 0.5, px/frame.
pub(crate) const MARKER_SLIP_PX: f32 = 0.35;
/// The imprint's motion over the markers rated as slip with probability 0.5, px/frame (0.08 mm).
pub(crate) const IMPRINT_SLIP_PX: f32 = 0.6;
/// A slip probability the baseline is sure of in one frame: the markers' common motion at
/// 0.59 px/frame, or the imprint 0.89 px/frame over them.
const SURE: f32 = 0.95;

/// Luma darker than this is a marker dot (or its rim) and tells nothing of the imprint.
const IMPRINT_DARK: u32 = 85;
/// A half-resolution pixel that holds some of a marker dot.
const MARKED: i16 = -1;
/// A half-resolution pixel this far from the untouched gel is part of the imprint.
const IMPRINT_DELTA: i16 = 6;
/// The largest imprint shift searched, half-resolution px a frame (1.3 mm at full resolution).
const IMPRINT_REACH: i32 = 10;
/// Fewer imprint pixels than this is no imprint to follow.
const MIN_IMPRINT_PIXELS: usize = 60;
/// The most imprint pixels compared (an even sample of them); bounds the cost of a large contact.
const MAX_IMPRINT_PIXELS: usize = 2048;

/// Follows the object's imprint on the gel from frame to frame: the shift, searched over
/// ±[`IMPRINT_REACH`] half-resolution pixels, that best matches the last frame's imprint (its
/// difference to the untouched gel, marker dots left out) to this frame's. A sliding object
/// carries its imprint across the gel while the markers, fixed in the gel, stay behind; under a
/// grip that holds, the two move together.
#[derive(Default)]
pub struct ImprintTracker {
    /// Half-resolution luma of the untouched gel (the first frame after a reset), of the last
    /// frame and of this one; and the imprint pixels of the last frame.
    reference: Vec<i16>,
    previous: Vec<i16>,
    current: Vec<i16>,
    points: Vec<u32>,
    /// This frame's change from the untouched gel per pixel, [`NO_CHANGE`] on a marker.
    changed: Vec<i16>,
    size: (usize, usize),
}

/// The shifts searched, (2 × [`IMPRINT_REACH`] + 1)².
const SHIFTS: usize = (2 * IMPRINT_REACH as usize + 1) * (2 * IMPRINT_REACH as usize + 1);
/// A change that no two lumas (0–255) make: a marker on either image.
const NO_CHANGE: i16 = i16::MIN;

impl ImprintTracker {
    pub fn reset(&mut self) {
        self.reference.clear();
    }

    /// Takes the next frame; returns the imprint's shift since the last one, full-resolution px,
    /// or None without a reference, without an imprint or without a clear best match.
    pub fn push(&mut self, frame: &Frame) -> Option<[f32; 2]> {
        let (w, h) = (frame.width as usize / 2, frame.height as usize / 2);
        let len = w * h;
        for v in [&mut self.reference, &mut self.previous, &mut self.current, &mut self.changed] {
            super::reserve(v, len);
        }
        super::reserve(&mut self.points, MAX_IMPRINT_PIXELS);
        self.current.clear();
        let row = frame.width as usize * 3;
        for y in 0..h {
            let (top, bottom) = (&frame.rgb[2 * y * row..][..row], &frame.rgb[(2 * y + 1) * row..][..row]);
            self.current.extend((0..w).map(|x| {
                let luma = crate::sensor::luma_x256;
                let i = 6 * x;
                let four = [
                    luma(&top[i..i + 3]),
                    luma(&top[i + 3..i + 6]),
                    luma(&bottom[i..i + 3]),
                    luma(&bottom[i + 3..i + 6]),
                ];
                if four.iter().any(|&l| l < IMPRINT_DARK << 8) {
                    MARKED
                } else {
                    (four.iter().sum::<u32>() >> 10) as i16
                }
            }));
        }
        let fresh = self.reference.len() != len || self.size != (w, h);
        self.size = (w, h);
        if fresh {
            self.reference.clear();
            self.reference.extend_from_slice(&self.current);
        }
        let shift = if fresh || self.previous.len() != len { None } else { self.shift() };
        std::mem::swap(&mut self.previous, &mut self.current);
        shift
    }

    /// The best shift from `previous` to `current`, full-resolution px.
    fn shift(&mut self) -> Option<[f32; 2]> {
        let (w, h) = self.size;
        let reach = IMPRINT_REACH as usize;
        if w <= 2 * reach || h <= 2 * reach {
            return None;
        }
        let (reference, previous) = (&self.reference, &self.previous);
        let imprint = |i: usize| {
            reference[i] != MARKED && previous[i] != MARKED && (previous[i] - reference[i]).abs() >= IMPRINT_DELTA
        };
        let inner = || (reach..h - reach).flat_map(move |y| (reach..w - reach).map(move |x| y * w + x));
        let count = inner().filter(|&i| imprint(i)).count();
        if count < MIN_IMPRINT_PIXELS {
            return None;
        }
        let stride = count.div_ceil(MAX_IMPRINT_PIXELS);
        self.points.clear();
        self.points.extend(inner().filter(|&i| imprint(i)).step_by(stride).map(|i| i as u32));
        // Mean absolute difference of the imprint at each shift, over the points whose shifted
        // place is no marker either. Point by point, the shifts' places are rows of the window
        // around it, which the compiler runs in vector lanes; the sums are whole numbers, so the
        // order they are added in changes nothing.
        let side = 2 * IMPRINT_REACH as usize + 1;
        let changed = &mut self.changed;
        changed.clear();
        changed.extend(self.current.iter().zip(&self.reference).map(|(&c, &r)| {
            if c == MARKED || r == MARKED {
                NO_CHANGE
            } else {
                c - r
            }
        }));
        let (mut sums, mut counts) = ([0u32; SHIFTS], [0u32; SHIFTS]);
        for &p in &self.points {
            let p = p as usize;
            let was = (self.previous[p] - self.reference[p]) as i32;
            let corner = p - reach * w - reach;
            for dy in 0..side {
                let row = &changed[corner + dy * w..][..side];
                let (sums, counts) = (&mut sums[dy * side..][..side], &mut counts[dy * side..][..side]);
                for ((s, n), &c) in sums.iter_mut().zip(counts.iter_mut()).zip(row) {
                    let valid = (c != NO_CHANGE) as u32;
                    *s += (c as i32 - was).unsigned_abs() * valid;
                    *n += valid;
                }
            }
        }
        let mut costs = [f32::INFINITY; SHIFTS];
        for ((cost, &sum), &n) in costs.iter_mut().zip(&sums).zip(&counts) {
            if 2 * n as usize >= self.points.len() {
                *cost = sum as f32 / n as f32;
            }
        }
        let side = side as i32;
        let cost = |dx: i32, dy: i32| costs[((dy + IMPRINT_REACH) * side + dx + IMPRINT_REACH) as usize];
        let (mut bx, mut by) = (0, 0);
        for dy in -IMPRINT_REACH..=IMPRINT_REACH {
            for dx in -IMPRINT_REACH..=IMPRINT_REACH {
                if cost(dx, dy) < cost(bx, by) {
                    (bx, by) = (dx, dy);
                }
            }
        }
        // A flat imprint (no texture, no edge in reach) matches everywhere alike: a shift must
        // match clearly better than none, or the imprint stayed within a pixel.
        let still = cost(0, 0);
        if !(cost(bx, by) < 0.8 * still && still - cost(bx, by) > 0.5) {
            (bx, by) = (0, 0);
        }
        // Sub-pixel: the vertex of the parabola through the best cost and its two neighbours.
        let refine = |lo: f32, mid: f32, hi: f32| {
            let curve = lo - 2.0 * mid + hi;
            if curve.is_finite() && curve > 0.0 {
                (0.5 * (lo - hi) / curve).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        };
        let at = |dx: i32, dy: i32| {
            if dx.abs() <= IMPRINT_REACH && dy.abs() <= IMPRINT_REACH {
                cost(dx, dy)
            } else {
                f32::INFINITY
            }
        };
        let fx = bx as f32 + refine(at(bx - 1, by), at(bx, by), at(bx + 1, by));
        let fy = by as f32 + refine(at(bx, by - 1), at(bx, by), at(bx, by + 1));
        Some([2.0 * fx, 2.0 * fy])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::physics::ContactState;

    fn frames(states: &[ContactState]) -> Vec<Frame> {
        crate::sim::gel::rendered_frames(3, states)
    }

    /// The live slip decision over `slip` in firm contact, as the slip detector `s` is sure of it.
    fn decide(s: &MarkerFlowSlip, slip: &[f32]) -> Vec<bool> {
        let mut gates = crate::perception::Gates::default();
        let rated = |&slip| crate::perception::Ratings { touch: 0.9, slip, slip_sure: s.is_sure(slip) };
        slip.iter().map(|p| gates.update(rated(p), 0.5, 0.5).1).collect()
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
        let decided = decide(&s, &probs);
        assert!(decided[3..].iter().all(|d| *d), "slip decided from the third frame on and all along: rated {probs:?}");
    }

    /// A grip that holds while the load on it rises: the shear drags the markers and the imprint
    /// together, and nothing slides.
    #[test]
    fn a_rising_load_on_a_grip_that_holds_is_not_slip() {
        let states: Vec<_> = (0..20)
            .map(|i| ContactState { normal_n: 3.0, shear_n: 0.1 * i as f64, stick_ratio: 0.8, ..Default::default() })
            .collect();
        let mut s = MarkerFlowSlip::new();
        let f = frames(&states);
        let worst = f.iter().map(|f| s.slip_probability(f)).fold(0f32, f32::max);
        assert!(worst < 0.2, "a held object under a rising load rated {worst} (imprint {})", s.last_imprint);
    }

    /// The first frame of a slow slide (0.15 mm, 2.4 px) carries the imprint past the markers,
    /// and the baseline is sure of it at once, before the markers' own flow says anything.
    #[test]
    fn a_slide_is_sure_from_its_first_frame() {
        let held = ContactState { normal_n: 3.0, shear_n: 2.3, stick_ratio: 0.1, ..Default::default() };
        let sliding = |mm: f64| ContactState {
            normal_n: 3.0,
            shear_n: 1.9,
            stick_ratio: 0.0,
            slipping: true,
            slip_disp_m: mm / 1000.0,
        };
        let f = frames(&[ContactState::default(), held, held, held, sliding(0.15), sliding(0.3)]);
        let mut s = MarkerFlowSlip::new();
        let rated: Vec<f32> = f.iter().map(|f| s.slip_probability(f)).collect();
        assert!(rated[2..4].iter().all(|p| *p < 0.2), "held: {rated:?}");
        assert!(s.is_sure(rated[4]), "the slide's first frame: {rated:?}, imprint {}", s.last_imprint);
        let decided = decide(&s, &rated);
        assert_eq!(decided[2..], [false, false, true, true], "slip decided on the slide's first frame");
    }

    #[test]
    fn the_imprint_of_a_frameless_gel_follows_nothing() {
        let f = frames(&[ContactState::default(); 3]);
        let mut t = ImprintTracker::default();
        assert_eq!(t.push(&f[0]), None, "the first frame is the reference");
        assert_eq!(t.push(&f[1]), None, "no imprint on the untouched gel");
        t.reset();
        assert_eq!(t.push(&f[2]), None, "a reset takes a new reference");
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
