//! Renders simulated GelSight Mini images (320×240 RGB) from a [`ContactState`]: the three-colour
//! LED illumination gradient, the marker dot grid, contact shading of a spherical indenter, the
//! object's surface texture, marker motion under shear, stick–slip, sensor noise and slow
//! lighting drift. Pure: the same state, time and seed give the same image.

use super::physics::ContactState;
use crate::sensor::{FRAME_HEIGHT, FRAME_WIDTH};

const W: usize = FRAME_WIDTH as usize;
const H: usize = FRAME_HEIGHT as usize;
/// Marker grid of the GelSight Mini's marker gel at 320×240.
const MARKER_COLS: usize = 9;
const MARKER_ROWS: usize = 7;
const MARKER_RADIUS: f32 = 3.6;
/// 0.0634 mm per pixel at 320×240 (GelSight Mini).
const PX_PER_MM: f32 = 1.0 / 0.0634;
/// Marker shift per newton of shear in the stuck region, px/N.
const SHEAR_PX_PER_N: f32 = 1.2;
/// Stick–slip: while the object slides, the gel surface creeps with it (0.15 of the object's travel
/// in the image) and snaps back every `STICK_SLIP_PERIOD_MM` of slide. The period is longer than the
/// slide of one frame at the fastest simulated slip (~2.5 mm), so the motion never aliases away.
const STICK_SLIP_AMP_PX: f32 = 7.0;
const STICK_SLIP_PERIOD_MM: f32 = 3.0;

/// A small deterministic generator for sensor noise (xorshift64*).
#[derive(Clone, Debug)]
pub struct Noise(u64);

impl Noise {
    pub fn new(seed: u64) -> Noise {
        Noise(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}

/// Where each marker is drawn in one frame, px (the ground truth of marker motion).
pub type MarkerPositions = [[f32; 2]; MARKER_COLS * MARKER_ROWS];

/// The renderer; holds the precomputed illumination so a frame costs little more than a copy.
pub struct GelRenderer {
    background: Vec<f32>,
    rest: MarkerPositions,
    noise: Noise,
    /// Marker positions of the last rendered frame.
    pub markers: MarkerPositions,
}

impl GelRenderer {
    pub fn new(seed: u64) -> GelRenderer {
        let mut background = vec![0f32; W * H * 3];
        for y in 0..H {
            for x in 0..W {
                let (xf, yf) = (x as f32, y as f32);
                // Red LEDs on the left, blue on the right, green along the bottom edge.
                let red = 70.0 * (-xf / 210.0).exp();
                let blue = 70.0 * (-(W as f32 - xf) / 210.0).exp();
                let green = 60.0 * (-(H as f32 - yf) / 160.0).exp();
                let dx = (xf - W as f32 / 2.0) / W as f32;
                let dy = (yf - H as f32 / 2.0) / H as f32;
                let vignette = 1.0 - 0.35 * (dx * dx + dy * dy);
                let i = (y * W + x) * 3;
                background[i] = (92.0 + red) * vignette;
                background[i + 1] = (98.0 + green) * vignette;
                background[i + 2] = (104.0 + blue) * vignette;
            }
        }
        let mut rest = [[0f32; 2]; MARKER_COLS * MARKER_ROWS];
        let (sx, sy) = (W as f32 / MARKER_COLS as f32, H as f32 / MARKER_ROWS as f32);
        for r in 0..MARKER_ROWS {
            for c in 0..MARKER_COLS {
                rest[r * MARKER_COLS + c] = [sx * (c as f32 + 0.5), sy * (r as f32 + 0.5)];
            }
        }
        GelRenderer { background, rest, noise: Noise::new(seed), markers: rest }
    }

    /// Marker positions without any contact.
    pub fn rest_markers(&self) -> &MarkerPositions {
        &self.rest
    }

    /// Draws the gel under `contact` at simulated time `t` (seconds) into `out` (RGB8, 320×240).
    pub fn render(&mut self, contact: &ContactState, t: f64, out: &mut [u8]) {
        assert_eq!(out.len(), W * H * 3, "render target must be 320×240 RGB");
        let drift = 1.0 + 0.02 * (t as f32 * std::f32::consts::TAU / 60.0).sin();
        let (cx, cy) = (W as f32 / 2.0, H as f32 / 2.0);
        let n = contact.normal_n as f32;
        // Hertz: the contact radius grows with the cube root of the load.
        let a = if n > 0.0 { (30.0 * n.cbrt()).clamp(4.0, 100.0) } else { 0.0 };
        let slide_px = contact.slip_disp_m as f32 * 1000.0 * PX_PER_MM;

        for (o, b) in out.iter_mut().zip(self.background.iter()) {
            *o = (b * drift) as u8;
        }
        if a > 0.0 {
            self.shade_contact(out, cx, cy, a, slide_px, drift);
        }
        self.place_markers(contact, cx, cy, a);
        for m in 0..self.markers.len() {
            let [mx, my] = self.markers[m];
            draw_dot(out, mx, my, MARKER_RADIUS);
        }
        for px in out.chunks_exact_mut(3) {
            let r = self.noise.next_u64();
            for (k, v) in px.iter_mut().enumerate() {
                let d = ((r >> (k * 8)) & 7) as i16 - 3;
                *v = (*v as i16 + d).clamp(0, 255) as u8;
            }
        }
    }

    fn shade_contact(&self, out: &mut [u8], cx: f32, cy: f32, a: f32, slide_px: f32, drift: f32) {
        // A sphere whose surface slope reaches 0.6 at the contact edge.
        let rs = a / 0.6;
        let y0 = (cy - a).floor().max(0.0) as usize;
        let y1 = ((cy + a).ceil() as usize).min(H - 1);
        let x0 = (cx - a).floor().max(0.0) as usize;
        let x1 = ((cx + a).ceil() as usize).min(W - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                let r2 = dx * dx + dy * dy;
                if r2 >= a * a {
                    continue;
                }
                let (nx, ny) = (dx / rs, dy / rs);
                let depth = 1.0 - r2 / (a * a);
                // The object's surface texture moves with the object as it slides (+y).
                let v = y as f32 - slide_px;
                let texture = 6.0 * ((x as f32 * 0.45).sin() * (v * 0.37).sin());
                let i = (y * W + x) * 3;
                let add = [-110.0 * nx, 110.0 * ny, 110.0 * nx];
                for k in 0..3 {
                    let value = out[i + k] as f32 + (add[k] + 18.0 * depth + texture * depth) * drift;
                    out[i + k] = value.clamp(0.0, 255.0) as u8;
                }
            }
        }
    }

    fn place_markers(&mut self, contact: &ContactState, cx: f32, cy: f32, a: f32) {
        let shear = SHEAR_PX_PER_N * contact.shear_n as f32;
        let stick_slip = if contact.slipping || contact.slip_disp_m > 0.0 {
            let mm = contact.slip_disp_m as f32 * 1000.0;
            STICK_SLIP_AMP_PX * (mm / STICK_SLIP_PERIOD_MM).fract()
        } else {
            0.0
        };
        let c = contact.stick_ratio as f32 * a;
        for (m, rest) in self.markers.iter_mut().zip(self.rest.iter()) {
            let (dx, dy) = (rest[0] - cx, rest[1] - cy);
            let r = (dx * dx + dy * dy).sqrt().max(1e-3);
            if a <= 0.0 {
                *m = *rest;
                continue;
            }
            // Cattaneo–Mindlin: full tangential displacement in the stick region, falling off over
            // the micro-slip annulus and decaying outside the contact.
            let profile = if r <= c {
                1.0
            } else if r <= a {
                1.0 - 0.6 * (r - c) / (a - c).max(1e-3)
            } else {
                0.4 * (-(r - a) / 15.0).exp()
            };
            let radial = if r <= a { 0.05 * a * (r / a) } else { 0.05 * a * (-(r - a) / 20.0).exp() };
            m[0] = rest[0] + radial * dx / r;
            m[1] = rest[1] + radial * dy / r + (shear + stick_slip) * profile;
        }
    }
}

/// An anti-aliased dark marker dot.
fn draw_dot(out: &mut [u8], mx: f32, my: f32, radius: f32) {
    let reach = radius + 1.5;
    let y0 = (my - reach).floor().max(0.0) as usize;
    let y1 = ((my + reach).ceil() as usize).min(H - 1);
    let x0 = (mx - reach).floor().max(0.0) as usize;
    let x1 = ((mx + reach).ceil() as usize).min(W - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = ((x as f32 - mx).powi(2) + (y as f32 - my).powi(2)).sqrt();
            let alpha = (radius + 0.5 - d).clamp(0.0, 1.0) * 0.85;
            if alpha > 0.0 {
                let i = (y * W + x) * 3;
                for k in 0..3 {
                    out[i + k] = (out[i + k] as f32 * (1.0 - alpha) + 25.0 * alpha) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render(c: &ContactState) -> (Vec<u8>, MarkerPositions) {
        let mut r = GelRenderer::new(7);
        let mut out = vec![0u8; W * H * 3];
        r.render(c, 0.0, &mut out);
        (out, r.markers)
    }

    #[test]
    fn same_state_same_image() {
        let c = ContactState { normal_n: 4.0, shear_n: 1.0, stick_ratio: 0.8, ..Default::default() };
        assert_eq!(render(&c).0, render(&c).0);
    }

    #[test]
    fn contact_changes_the_centre_not_the_corner() {
        let (free, _) = render(&ContactState::default());
        let (pressed, _) = render(&ContactState { normal_n: 4.0, stick_ratio: 1.0, ..Default::default() });
        let diff = |x: usize, y: usize| {
            let i = (y * W + x) * 3;
            (0..3).map(|k| (free[i + k] as i32 - pressed[i + k] as i32).abs()).sum::<i32>()
        };
        assert!(diff(160 + 20, 120 + 5) > 30, "centre of contact must change");
        assert!(diff(5, 5) < 15, "far corner must not");
    }

    #[test]
    fn markers_shift_along_shear() {
        let (_, still) = render(&ContactState { normal_n: 4.0, stick_ratio: 1.0, ..Default::default() });
        let (_, sheared) =
            render(&ContactState { normal_n: 4.0, shear_n: 2.0, stick_ratio: 0.5, ..Default::default() });
        let centre = MARKER_ROWS / 2 * MARKER_COLS + MARKER_COLS / 2;
        let dy = sheared[centre][1] - still[centre][1];
        assert!((dy - 2.4).abs() < 0.01, "centre marker moves by the full shear: {dy}");
        assert!((sheared[0][1] - still[0][1]).abs() < 0.01, "corner marker far from contact barely moves");
    }
}
