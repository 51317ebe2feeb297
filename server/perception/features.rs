//! Per-frame features of the marker field and the contact, computed causally (frame by frame, no
//! look-ahead): the input of the learned slip model and the material of non-learned rules.
//!
//! Markers found in the reference frame (the untouched gel at Start) become tracks; each new frame
//! moves every track to the nearest dot within reach. From the frame-to-frame displacements `d`
//! and the displacements since the reference `D` come: the common translation, the mean
//! magnitude, what a rigid motion (translation + rotation) cannot explain, divergence and curl
//! around the contact, the spread of motion directions (entropy, as in Hu et al. 2023), from the
//! colours the share of the gel in contact and how fast the image changes, and last how far the
//! object's imprint moved over the markers ([`ImprintTracker`]: together under a grip that holds,
//! apart in a slide). A model trained on fewer features reads the first ones, in this order.

use super::baseline::{ImprintTracker, MarkerFinder};
use crate::sensor::Frame;

/// Length of the feature vector.
pub const FEATURES: usize = 13;

/// Names of the features, in order (the columns of `eval features`).
pub const NAMES: [&str; FEATURES] = [
    "contact_share",
    "contact_change",
    "common_motion",
    "mean_motion",
    "nonrigid_motion",
    "mean_displacement",
    "nonrigid_displacement",
    "divergence",
    "curl",
    "direction_entropy",
    "tracked_share",
    "image_change",
    "imprint_motion",
];

const STRIDE: u32 = 4;
const COLOUR_DELTA: i16 = 15;
/// A track follows a dot that moved at most this far since the last frame, px.
const REACH_PX: f32 = 7.0;
/// Motion below this is noise for the direction histogram, px/frame.
const MOVING_PX: f32 = 0.3;

#[derive(Clone, Copy, Debug)]
struct Track {
    origin: [f32; 2],
    pos: [f32; 2],
    last_step: Option<[f32; 2]>,
}

/// Computes [`FEATURES`] numbers per frame; keeps its buffers between frames.
pub struct SlipFeatures {
    finder: MarkerFinder,
    imprint: ImprintTracker,
    tracks: Vec<Track>,
    reference: Vec<[u8; 3]>,
    previous: Vec<[u8; 3]>,
    current: Vec<[u8; 3]>,
    last_contact: f32,
    /// Per-frame scratch of the matched tracks: position, last step, displacement since Start.
    pts: Vec<[f32; 2]>,
    steps: Vec<[f32; 2]>,
    disp: Vec<[f32; 2]>,
}

impl Default for SlipFeatures {
    fn default() -> Self {
        Self::new()
    }
}

fn samples(frame: &Frame, out: &mut Vec<[u8; 3]>) {
    out.clear();
    super::reserve(out, ((frame.height / STRIDE) * (frame.width / STRIDE)) as usize);
    for j in 0..frame.height / STRIDE {
        for i in 0..frame.width / STRIDE {
            out.push(frame.pixel(i * STRIDE, j * STRIDE));
        }
    }
}

/// What a translation plus a small rotation about the centroid leaves unexplained of the
/// displacements `v` at points `p`: RMS residual, px.
fn nonrigid(p: &[[f32; 2]], v: &[[f32; 2]]) -> f32 {
    let n = p.len();
    if n < 3 {
        return 0.0;
    }
    let c = p.iter().fold([0f32; 2], |a, q| [a[0] + q[0] / n as f32, a[1] + q[1] / n as f32]);
    let t = v.iter().fold([0f32; 2], |a, q| [a[0] + q[0] / n as f32, a[1] + q[1] / n as f32]);
    let (mut num, mut den) = (0f32, 0f32);
    for (q, d) in p.iter().zip(v) {
        let (x, y) = (q[0] - c[0], q[1] - c[1]);
        num += x * (d[1] - t[1]) - y * (d[0] - t[0]);
        den += x * x + y * y;
    }
    let theta = if den > 0.0 { num / den } else { 0.0 };
    let mut sq = 0f32;
    for (q, d) in p.iter().zip(v) {
        let (x, y) = (q[0] - c[0], q[1] - c[1]);
        let (rx, ry) = (d[0] - t[0] + theta * y, d[1] - t[1] - theta * x);
        sq += rx * rx + ry * ry;
    }
    (sq / n as f32).sqrt()
}

impl SlipFeatures {
    pub fn new() -> SlipFeatures {
        SlipFeatures {
            finder: MarkerFinder::new(),
            imprint: ImprintTracker::default(),
            tracks: Vec::with_capacity(256),
            reference: Vec::new(),
            previous: Vec::new(),
            current: Vec::new(),
            last_contact: 0.0,
            pts: Vec::with_capacity(256),
            steps: Vec::with_capacity(256),
            disp: Vec::with_capacity(256),
        }
    }

    /// Starts over with `reference` as the untouched gel.
    pub fn reset(&mut self, reference: &Frame) {
        samples(reference, &mut self.reference);
        super::reserve(&mut self.previous, self.reference.len());
        self.previous.clone_from(&self.reference);
        self.tracks.clear();
        for &m in self.finder.find(reference) {
            self.tracks.push(Track { origin: m, pos: m, last_step: None });
        }
        self.last_contact = 0.0;
        self.imprint.reset();
        self.imprint.push(reference);
    }

    /// The features of `frame`, which follows the frames seen since [`reset`](Self::reset).
    pub fn push(&mut self, frame: &Frame) -> [f32; FEATURES] {
        samples(frame, &mut self.current);
        let n = self.current.len().max(1) as f32;
        let (mut changed, mut change, mut cx, mut cy) = (0f32, 0f32, 0f32, 0f32);
        let cols = (frame.width / STRIDE) as usize;
        for (k, ((now, then), prev)) in self.current.iter().zip(&self.reference).zip(&self.previous).enumerate() {
            if (0..3).any(|c| (now[c] as i16 - then[c] as i16).abs() > COLOUR_DELTA) {
                changed += 1.0;
                cx += ((k % cols) as u32 * STRIDE) as f32;
                cy += ((k / cols) as u32 * STRIDE) as f32;
            }
            change += (0..3).map(|c| (now[c] as i16 - prev[c] as i16).unsigned_abs() as f32).sum::<f32>() / 3.0;
        }
        std::mem::swap(&mut self.previous, &mut self.current);
        let contact = changed / n;
        let centre = if changed > 0.0 {
            [cx / changed, cy / changed]
        } else {
            [frame.width as f32 / 2.0, frame.height as f32 / 2.0]
        };

        // Follow every track to the nearest dot within reach.
        let dots = self.finder.find(frame);
        let mut matched = 0usize;
        for t in self.tracks.iter_mut() {
            let best = dots
                .iter()
                .map(|d| (d, (d[0] - t.pos[0]).hypot(d[1] - t.pos[1])))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .filter(|(_, dist)| *dist <= REACH_PX);
            t.last_step = best.map(|(d, _)| {
                let step = [d[0] - t.pos[0], d[1] - t.pos[1]];
                t.pos = *d;
                step
            });
            matched += best.is_some() as usize;
        }

        let (pts, steps, disp) = (&mut self.pts, &mut self.steps, &mut self.disp);
        pts.clear();
        steps.clear();
        disp.clear();
        for t in &self.tracks {
            if let Some(s) = t.last_step {
                pts.push(t.pos);
                steps.push(s);
                disp.push([t.pos[0] - t.origin[0], t.pos[1] - t.origin[1]]);
            }
        }
        let m = steps.len().max(1) as f32;
        let mean = |v: &[[f32; 2]]| v.iter().fold([0f32; 2], |a, q| [a[0] + q[0] / m, a[1] + q[1] / m]);
        let common = mean(steps);
        let mean_motion = steps.iter().map(|s| s[0].hypot(s[1])).sum::<f32>() / m;
        let mean_disp = disp.iter().map(|s| s[0].hypot(s[1])).sum::<f32>() / m;
        let (mut div, mut curl) = (0f32, 0f32);
        for (p, d) in pts.iter().zip(disp.iter()) {
            let (rx, ry) = (p[0] - centre[0], p[1] - centre[1]);
            let r = rx.hypot(ry).max(1.0);
            div += (d[0] * rx + d[1] * ry) / r / m;
            curl += (d[1] * rx - d[0] * ry) / r / m;
        }
        let mut bins = [0f32; 8];
        let (mut moving, mut movers) = (0f32, [0f32; 2]);
        for s in steps.iter() {
            if s[0].hypot(s[1]) >= MOVING_PX {
                let a = s[1].atan2(s[0]) + std::f32::consts::PI;
                bins[((a / std::f32::consts::TAU * 8.0) as usize).min(7)] += 1.0;
                moving += 1.0;
                movers = [movers[0] + s[0], movers[1] + s[1]];
            }
        }
        // The markers that moved carry the gel; fewer than four moving is noise, as for the
        // baseline's marker flow.
        let carried = if moving >= 4.0 { [movers[0] / moving, movers[1] / moving] } else { [0.0, 0.0] };
        let entropy = if moving > 0.0 {
            -bins.iter().filter(|b| **b > 0.0).map(|b| (b / moving) * (b / moving).ln()).sum::<f32>() / 8f32.ln()
        } else {
            0.0
        };
        // The imprint's step less the moving markers' step, px/frame; 0 without an imprint to follow.
        let imprint = self.imprint.push(frame).map_or(0.0, |[x, y]| (x - carried[0]).hypot(y - carried[1]));
        let f = [
            contact,
            contact - self.last_contact,
            common[0].hypot(common[1]),
            mean_motion,
            nonrigid(pts, steps),
            mean_disp,
            nonrigid(pts, disp),
            div,
            curl,
            entropy,
            matched as f32 / self.tracks.len().max(1) as f32,
            change / n,
            imprint,
        ];
        self.last_contact = contact;
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::physics::ContactState;

    /// The last feature of every frame of `states`, rendered, after the untouched gel.
    fn imprint_motion(states: &[ContactState]) -> Vec<f32> {
        let mut all = vec![ContactState::default()];
        all.extend_from_slice(states);
        let frames = crate::sim::gel::rendered_frames(3, &all);
        let mut features = SlipFeatures::new();
        features.reset(&frames[0]);
        frames[1..].iter().map(|f| features.push(f)[NAMES.len() - 1]).collect()
    }

    #[test]
    fn the_imprint_moves_over_the_markers_in_a_slide_and_with_them_under_a_rising_load() {
        assert_eq!(NAMES[FEATURES - 1], "imprint_motion");
        let held: Vec<_> = (0..15)
            .map(|i| ContactState { normal_n: 3.0, shear_n: 0.1 * i as f64, stick_ratio: 0.8, ..Default::default() })
            .collect();
        let sliding: Vec<_> = (0..15)
            .map(|i| ContactState {
                normal_n: 4.0,
                shear_n: 1.9,
                stick_ratio: 0.0,
                slipping: true,
                slip_disp_m: i as f64 * 0.00015,
            })
            .collect();
        let (held, sliding) = (imprint_motion(&held), imprint_motion(&sliding));
        let worst_held = held.iter().copied().fold(0f32, f32::max);
        let mut slid = sliding[2..].to_vec();
        slid.sort_by(f32::total_cmp);
        assert!(worst_held < 0.6, "held: {held:?}");
        assert!(slid[slid.len() / 2] > 1.5, "a 0.15 mm/frame slide (2.4 px): {sliding:?}");
    }

    #[test]
    fn a_rigid_motion_has_no_nonrigid_part() {
        let p = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]];
        // Translation (1, 2) plus a rotation of 0.01 rad about the centroid (5, 5).
        let v: Vec<[f32; 2]> = p.iter().map(|q| [1.0 - 0.01 * (q[1] - 5.0), 2.0 + 0.01 * (q[0] - 5.0)]).collect();
        assert!(nonrigid(&p, &v) < 1e-4, "{}", nonrigid(&p, &v));
        // One point moving against the others is not rigid.
        let mut w = v.clone();
        w[0] = [-1.0, -2.0];
        assert!(nonrigid(&p, &w) > 1.0);
    }
}
