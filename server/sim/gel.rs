//! Renders simulated GelSight Mini images (320×240 RGB) from a [`ContactState`]: the three-colour
//! LED illumination (fitted to the untouched frames of the shared real recordings: teal-blue
//! edges, a lavender centre, greener towards the bottom), the 8×10 marker dot grid, contact
//! shading from the indenter's geometry ([`Indenter`]: sphere, cylinder, flat box, textured
//! sphere) as photometric-stereo colour from the surface slopes, the object's texture, marker
//! displacement under shear with the Cattaneo–Mindlin stick region (incipient slip: the rim of
//! the contact slips first), gross slip (texture and contact patch translate), stick–slip,
//! sensor noise and slow lighting drift. Each seed varies the illumination a little, as sensors
//! differ. Pure: the same state, time and seed give the same image. See docs/simulator.md.

use super::physics::ContactState;
use crate::sensor::{FRAME_HEIGHT, FRAME_WIDTH};

const W: usize = FRAME_WIDTH as usize;
const H: usize = FRAME_HEIGHT as usize;
/// Marker grid of the GelSight Mini's marker gel at 320×240 (8×10, 32 px apart, as in the real
/// recordings the models learn from).
const MARKER_COLS: usize = 10;
const MARKER_ROWS: usize = 8;
const MARKER_PITCH: f32 = 32.0;
const MARKER_RADIUS: f32 = 4.6;
/// 0.0634 mm per pixel at 320×240 (GelSight Mini).
const PX_PER_MM: f32 = 1.0 / 0.0634;
/// Marker shift per newton of shear in the stuck region, px/N.
const SHEAR_PX_PER_N: f32 = 1.2;
/// Stick–slip: while the object slides, the gel surface creeps with it (0.15 of the object's travel
/// in the image) and snaps back every `STICK_SLIP_PERIOD_MM` of slide. The period is longer than the
/// slide of one frame at the fastest simulated slip (~2.5 mm), so the motion never aliases away.
const STICK_SLIP_AMP_PX: f32 = 7.0;
const STICK_SLIP_PERIOD_MM: f32 = 3.0;
/// In gross slip the contact patch travels with the object, at this share of the object's slide
/// and at most this far, px. A modelling choice, not a measurement: at the full share the patch
/// runs away from the markers it deforms within a few frames, which the real recordings do not
/// show at the start of a slip.
const PATCH_FOLLOW: f32 = 0.5;
const MAX_PATCH_TRAVEL_PX: f32 = 40.0;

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
    /// The sensor's fixed-pattern noise, per pixel and channel: the same in every frame.
    grain: Vec<i8>,
    rest: MarkerPositions,
    noise: Noise,
    /// Marker positions of the last rendered frame.
    pub markers: MarkerPositions,
    pub indenter: Indenter,
}

/// The shape pressing into the gel: it sets the contact patch and its shading.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Indenter {
    /// A ball or a rounded object (Hertz contact, a disc).
    #[default]
    Sphere,
    /// A bottle or handle lying across the gel: a long patch, curved across.
    Cylinder,
    /// A flat face with edges (a box): flat inside, the edges light up.
    Box,
    /// A rounded object with a rough surface (fruit, knit): a sphere with bumps.
    Textured,
}

impl Indenter {
    /// Depth (0 outside, up to 1) and surface slope of the shape at (dx, dy) from the contact
    /// centre, for a contact of half-size `a`, px. `tx`, `ty`: texture coordinates (they move with
    /// the object).
    #[inline]
    fn surface(self, dx: f32, dy: f32, a: f32, tx: f32, ty: f32) -> Option<(f32, f32, f32)> {
        match self {
            Indenter::Sphere | Indenter::Textured => {
                let r2 = dx * dx + dy * dy;
                if r2 >= a * a {
                    return None;
                }
                let (mut h, mut sx, mut sy) = (1.0 - r2 / (a * a), -dx / a, -dy / a);
                if self == Indenter::Textured {
                    let (k, amp) = (0.55, 0.35);
                    let (s1, c1, s2, c2) = ((tx * k).sin(), (tx * k).cos(), (ty * k).sin(), (ty * k).cos());
                    h *= 1.0 + 0.15 * s1 * s2;
                    sx += amp * c1 * s2 * h;
                    sy += amp * s1 * c2 * h;
                }
                Some((h, sx, sy))
            }
            Indenter::Cylinder => {
                let half = 2.2 * a;
                if dy.abs() >= a || dx.abs() >= half {
                    return None;
                }
                // Rounded ends over the last 0.4 a of the length.
                let end = ((half - dx.abs()) / (0.4 * a)).min(1.0);
                let h = (1.0 - dy * dy / (a * a)) * end;
                let sx = if end < 1.0 { -dx.signum() * 0.8 } else { 0.0 };
                Some((h, sx, -dy / a))
            }
            Indenter::Box => {
                let m = dx.abs().max(dy.abs());
                if m >= a {
                    return None;
                }
                let edge = 0.22 * a;
                let h = ((a - m) / edge).min(1.0);
                let (sx, sy) = if h < 1.0 {
                    if dx.abs() > dy.abs() {
                        (-dx.signum(), 0.0)
                    } else {
                        (0.0, -dy.signum())
                    }
                } else {
                    (0.0, 0.0)
                };
                Some((h, sx, sy))
            }
        }
    }
}

impl GelRenderer {
    pub fn new(seed: u64) -> GelRenderer {
        let mut noise = Noise::new(seed ^ 0x5EED);
        let mut vary = |spread: f32| 1.0 + spread * ((noise.next_u64() % 2001) as f32 / 1000.0 - 1.0);
        // Sensor to sensor: the bright centre sits a little elsewhere, the LEDs differ a little.
        let (gx, gy) = (160.0 * vary(0.08), 125.0 * vary(0.1));
        let (kr, kg, kb) = (vary(0.08), vary(0.06), vary(0.08));
        let mut background = vec![0f32; W * H * 3];
        for y in 0..H {
            for x in 0..W {
                let (xf, yf) = (x as f32, y as f32);
                let (dx, dy) = (xf - gx, yf - gy);
                // The lavender glow in the middle of the gel.
                let glow = (-(dx * dx / (2.0 * 85.0 * 85.0) + dy * dy / (2.0 * 70.0 * 70.0))).exp();
                let (u, v) = (xf / W as f32, yf / H as f32);
                let edge = (xf - W as f32 / 2.0).abs() / (W as f32 / 2.0);
                let i = (y * W + x) * 3;
                background[i] = (22.0 + 75.0 * glow + 35.0 * v) * kr;
                background[i + 1] = (115.0 - 35.0 * u - 10.0 * v + 20.0 * glow) * kg;
                background[i + 2] = (75.0 + 70.0 * glow + 50.0 * (1.0 - v) - 10.0 * edge) * kb;
            }
        }
        let mut rest = [[0f32; 2]; MARKER_COLS * MARKER_ROWS];
        let (ox, oy) = (
            (W as f32 - MARKER_PITCH * (MARKER_COLS - 1) as f32) / 2.0,
            (H as f32 - MARKER_PITCH * (MARKER_ROWS - 1) as f32) / 2.0,
        );
        for r in 0..MARKER_ROWS {
            for c in 0..MARKER_COLS {
                rest[r * MARKER_COLS + c] = [ox + MARKER_PITCH * c as f32, oy + MARKER_PITCH * r as f32];
            }
        }
        let grain = (0..W * H * 3).map(|_| (noise.next_u64() % 7) as i8 - 3).collect();
        GelRenderer { background, grain, rest, noise: Noise::new(seed), markers: rest, indenter: Indenter::Sphere }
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
        // Where the object sticks, the gel's surface and the object's imprint on it are carried
        // along by the shear, as the markers are; in gross slip the object, and with it the
        // contact patch, travels along the gel.
        let stuck_px = SHEAR_PX_PER_N * contact.shear_n as f32;
        let slide_px = contact.slip_disp_m as f32 * 1000.0 * PX_PER_MM + stuck_px;
        let cy = cy + (PATCH_FOLLOW * (slide_px - stuck_px)).min(MAX_PATCH_TRAVEL_PX);

        for (o, b) in out.iter_mut().zip(self.background.iter()) {
            *o = (b * drift) as u8;
        }
        if a > 0.0 {
            self.shade_contact(out, cx, cy + stuck_px, a, slide_px, drift);
        }
        self.place_markers(contact, cx, cy, a);
        for m in 0..self.markers.len() {
            let [mx, my] = self.markers[m];
            draw_dot(out, mx, my, MARKER_RADIUS);
        }
        // Fixed-pattern noise, and a level of temporal noise on one channel in 16: the real
        // sensor's frames barely change from frame to frame where nothing moves (simulator.md).
        for (px, grain) in out.chunks_exact_mut(3).zip(self.grain.chunks_exact(3)) {
            let r = self.noise.next_u64();
            for (k, (v, g)) in px.iter_mut().zip(grain).enumerate() {
                let d = match (r >> (k * 8)) & 31 {
                    0 => -1,
                    1 => 1,
                    _ => 0,
                };
                *v = (*v as i16 + *g as i16 + d).clamp(0, 255) as u8;
            }
        }
    }

    fn shade_contact(&self, out: &mut [u8], cx: f32, cy: f32, a: f32, slide_px: f32, drift: f32) {
        let reach = if self.indenter == Indenter::Cylinder { 2.2 * a } else { a };
        let y0 = (cy - a).floor().max(0.0) as usize;
        let y1 = ((cy + a).ceil().max(0.0) as usize).min(H - 1);
        let x0 = (cx - reach).floor().max(0.0) as usize;
        let x1 = ((cx + reach).ceil().max(0.0) as usize).min(W - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                // The object's surface texture moves with the object as it slides (+y).
                let (tx, ty) = (x as f32, y as f32 - slide_px);
                let Some((depth, sx, sy)) = self.indenter.surface(dx, dy, a, tx, ty) else { continue };
                let texture = 6.0 * ((tx * 0.45).sin() * (ty * 0.37).sin());
                // Photometric stereo: each LED colour lights the slopes that face it, as on the
                // real sensor (red on slopes facing up-right, blue and some green on those facing
                // down-left). The gel smooths the patch's rim: shading fades in over its edge.
                let fade = (depth * 3.0).min(1.0);
                let (toward_red, lit) = ((sy - sx) * fade, depth * fade);
                let add =
                    [45.0 * toward_red + 30.0 * lit, -12.0 * toward_red + 8.0 * lit, -40.0 * toward_red + 25.0 * lit];
                let i = (y * W + x) * 3;
                for k in 0..3 {
                    let value = out[i + k] as f32 + (add[k] + texture * depth) * drift;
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

/// The markers' colour in the real recordings: near black, a little green.
const MARKER_RGB: [f32; 3] = [22.0, 30.0, 28.0];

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
            let alpha = (radius + 0.5 - d).clamp(0.0, 1.0) * 0.9;
            if alpha > 0.0 {
                let i = (y * W + x) * 3;
                for k in 0..3 {
                    out[i + k] = (out[i + k] as f32 * (1.0 - alpha) + MARKER_RGB[k] * alpha) as u8;
                }
            }
        }
    }
}

/// The frames a sensor would capture through `states`, one every 40 ms, rendered by a
/// renderer of `seed`.
pub fn rendered_frames(seed: u64, states: &[ContactState]) -> Vec<crate::sensor::Frame> {
    let mut r = GelRenderer::new(seed);
    let t0 = std::time::Instant::now();
    states
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let mut rgb = vec![0; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
            r.render(c, i as f64 / 25.0, &mut rgb);
            crate::sensor::Frame {
                seq: i as u64,
                captured: t0,
                width: FRAME_WIDTH,
                height: FRAME_HEIGHT,
                rgb,
                truth: None,
            }
        })
        .collect()
}

/// A sphere pressed into the gel to 4 N over 10 frames, held, slid 0.1 mm a frame for 20 frames
/// from frame 40 (frames a learned detector is sure of), then held where it stopped: 90 frames at
/// 25 fps, for measuring and checking the slip detectors on a slide they see.
pub fn rendered_slide() -> Vec<crate::sensor::Frame> {
    let states: Vec<ContactState> = (0..90u32)
        .map(|f| {
            let normal_n = 4.0 * (f.saturating_sub(4) as f64 / 10.0).min(1.0);
            match f {
                0..40 => ContactState { normal_n, stick_ratio: 1.0, ..Default::default() },
                40..60 => ContactState {
                    normal_n,
                    shear_n: 0.6 * normal_n,
                    slipping: true,
                    slip_disp_m: 1e-4 * (f - 39) as f64,
                    ..Default::default()
                },
                _ => ContactState { normal_n, stick_ratio: 1.0, slip_disp_m: 2e-3, ..Default::default() },
            }
        })
        .collect();
    rendered_frames(1, &states)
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
        // The marker nearest the contact centre.
        let centre = (0..still.len())
            .min_by(|&i, &j| {
                let d = |k: usize| (still[k][0] - 160.0).hypot(still[k][1] - 120.0);
                d(i).total_cmp(&d(j))
            })
            .unwrap();
        let dy = sheared[centre][1] - still[centre][1];
        assert!((dy - 2.4).abs() < 0.01, "centre marker moves by the full shear: {dy}");
        assert!((sheared[0][1] - still[0][1]).abs() < 0.01, "corner marker far from contact barely moves");
    }
}
