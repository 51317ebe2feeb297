//! The gel simulator against its physics and against the real sensor: no slip below μN,
//! incipient slip that grows with the load, gross slip above μN, ground-truth labels that agree
//! with the marker motion in the rendered images, and illumination close to a real untouched
//! GelSight Mini frame (fixture from the shared recordings, BSD-2-Clause).

use sixthfinger::perception::{baseline::MarkerFlowSlip, SlipDetector};
use sixthfinger::sensor::Frame;
use sixthfinger::sim::gel::{GelRenderer, Indenter};
use sixthfinger::sim::physics::World;
use std::time::Instant;

const W: usize = 320;
const H: usize = 240;

/// A finger holding `mass_kg` at `friction` with a grip current of `current_a`, settled.
fn holding(mass_kg: f64, friction: f64, current_a: f64) -> World {
    let mut w = World::new(mass_kg, friction);
    w.finger.torque = true;
    w.finger.goal_closure = 1.0;
    w.finger.goal_current_a = current_a;
    w.advance_to(1.0);
    w
}

#[test]
fn no_slip_while_the_load_stays_below_mu_n() {
    // 4 N grip at μ 0.6 holds up to 2.4 N: every mass below 240 g stays put for two seconds.
    for grams in [50.0, 100.0, 150.0, 200.0, 230.0] {
        let mut w = holding(grams / 1000.0, 0.6, 0.5);
        let n = w.normal_force();
        assert!(w.load() < 0.6 * n, "{grams} g: load {} vs μN {}", w.load(), 0.6 * n);
        w.advance_to(3.0);
        let c = w.contact();
        assert!(!c.slipping && c.slip_disp_m == 0.0, "{grams} g slipped: {c:?}");
    }
}

#[test]
fn incipient_slip_area_grows_monotonically_with_load() {
    // Pour water in, 5 g at a time, while the grip stays: the slipping annulus of the contact
    // (1 − c²/a², Cattaneo–Mindlin) must only grow, until gross slip.
    let mut w = holding(0.05, 0.6, 0.5);
    let mut last_area = -1.0;
    let mut t = 1.0;
    let mut gross_at = None;
    for step in 0..60 {
        w.object.mass_kg += 0.005;
        t += 0.02;
        w.advance_to(t);
        let c = w.contact();
        if c.slipping {
            gross_at = Some(w.object.mass_kg);
            break;
        }
        let area = 1.0 - c.stick_ratio * c.stick_ratio;
        assert!(area >= last_area - 1e-12, "step {step}: slipping area fell from {last_area} to {area}");
        last_area = area;
    }
    let gross = gross_at.expect("the object slides once the load passes μN");
    assert!(last_area > 0.8, "near μN almost all of the contact slips: {last_area}");
    // Gross slip starts where the load reaches μN = 0.6 × 4 N = 2.4 N, i.e. about 245 g.
    assert!((0.235..=0.26).contains(&gross), "gross slip at {gross} kg");
}

#[test]
fn gross_slip_above_mu_n() {
    let mut w = holding(0.2, 0.6, 0.5);
    w.object.mass_kg = 0.35; // 3.4 N on a 2.4 N capacity
    w.advance_to(1.1);
    let c = w.contact();
    assert!(c.slipping && c.stick_ratio == 0.0, "{c:?}");
    w.advance_to(1.3);
    assert!(w.contact().slip_disp_m > c.slip_disp_m, "it keeps sliding");
}

fn frame(rgb: Vec<u8>, seq: u64) -> Frame {
    Frame { seq, captured: Instant::now(), width: W as u32, height: H as u32, rgb, truth: None }
}

#[test]
fn ground_truth_agrees_with_the_rendered_marker_motion() {
    // Hold a cup, then pour until it slides: at 25 fps, compare the simulator's gross-slip label
    // of each frame with the motion of the markers found in the rendered image.
    for indenter in [Indenter::Sphere, Indenter::Cylinder, Indenter::Box, Indenter::Textured] {
        let mut w = holding(0.2, 0.6, 0.5);
        let mut r = GelRenderer::new(5);
        r.indenter = indenter;
        let mut slip = MarkerFlowSlip::new();
        let (mut t, mut rgb) = (1.0, vec![0u8; W * H * 3]);
        let (mut stuck_scores, mut slipping_scores) = (Vec::new(), Vec::new());
        for k in 0..60 {
            if k == 25 {
                w.object.mass_kg = 0.3; // 2.9 N on a 2.4 N capacity: it slides
            }
            t += 0.04;
            w.advance_to(t);
            let c = w.contact();
            if c.normal_n == 0.0 {
                break; // dropped
            }
            r.render(&c, t, &mut rgb);
            slip.slip_probability(&frame(rgb.clone(), k));
            if k > 2 {
                if c.slipping {
                    slipping_scores.push(slip.last_score);
                } else if k < 25 {
                    stuck_scores.push(slip.last_score);
                }
            }
        }
        assert!(slipping_scores.len() >= 3, "{indenter:?}: too few slipping frames");
        let max_stuck = stuck_scores.iter().cloned().fold(0.0, f32::max);
        let mut s = slipping_scores.clone();
        s.sort_by(f32::total_cmp);
        let median_slipping = s[s.len() / 2];
        assert!(max_stuck < 0.2, "{indenter:?}: markers moved while stuck: {stuck_scores:?}");
        assert!(median_slipping > 0.5, "{indenter:?}: markers hardly moved in gross slip: {slipping_scores:?}");
    }
}

#[test]
fn untouched_gel_looks_like_a_real_one() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/gelsight/untouched.png");
    let real = image::open(path).unwrap().to_rgb8().into_raw();
    let mut sim = vec![0u8; W * H * 3];
    GelRenderer::new(1).render(&Default::default(), 0.0, &mut sim);
    // Mean colour of 4×3 blocks, markers included, compared channel by channel.
    let block_mean = |img: &[u8], bx: usize, by: usize| {
        let mut s = [0f64; 3];
        for y in by * 80..(by + 1) * 80 {
            for x in bx * 80..(bx + 1) * 80 {
                for k in 0..3 {
                    s[k] += img[(y * W + x) * 3 + k] as f64;
                }
            }
        }
        s.map(|v| v / 6400.0)
    };
    let mut worst = 0f64;
    for by in 0..3 {
        for bx in 0..4 {
            let (a, b) = (block_mean(&real, bx, by), block_mean(&sim, bx, by));
            for k in 0..3 {
                worst = worst.max((a[k] - b[k]).abs());
            }
        }
    }
    assert!(worst < 25.0, "the simulated illumination is off by up to {worst:.0} levels in some block");
}
