//! How each detector rates simulated gel, phase by phase: a scripted grasp (untouched, pressing,
//! held under a light and then a heavy load, sliding) for every indenter, rendered by the gel
//! simulator and rated by the shipped models and the baselines. The medians per phase say how
//! each reads the renderer's frames (docs/evaluation.md, "The learned detectors on simulated gel").
//!
//! Run: `cargo run --release --example sim_models [NORMAL_N [SLIDE_MM_PER_FRAME [TREMOR_N]]]`
//! (defaults 4 N, 0.1 mm a frame, no tremor: the amplitude of a 9 Hz shear oscillation added
//! while the object is held, the shake of an arm).

use sixthfinger::perception::baseline::{DiffTouch, MarkerFlowSlip};
use sixthfinger::perception::features::SlipFeatures;
use sixthfinger::perception::model::{FusedSlip, LearnedSlip, LearnedTouch, WindowSlip};
use sixthfinger::perception::{SlipDetector, TouchDetector};
use sixthfinger::sensor::Frame;
use sixthfinger::sim::gel::{GelRenderer, Indenter};
use sixthfinger::sim::physics::ContactState;
use std::path::Path;
use std::time::Instant;

const MU: f64 = 0.6;
const PHASES: [&str; 5] = ["untouched", "pressing", "load < 0.4 μN", "load 0.4–0.8 μN", "sliding"];
/// First frame of each phase, and the end of the last.
const STARTS: [u32; 6] = [1, 5, 15, 27, 40, 70];

/// The contact at frame `f` of the script.
fn script(f: u32, normal_n: f64, slide_m: f64, tremor_n: f64) -> ContactState {
    let shake = tremor_n * (f as f64 / 25.0 * 9.0 * std::f64::consts::TAU).sin();
    let stuck = |q: f64| ContactState {
        normal_n,
        shear_n: (q + shake).max(0.0),
        stick_ratio: (1.0 - (q + shake).max(0.0) / (MU * normal_n)).min(1.0).cbrt(),
        ..Default::default()
    };
    match f {
        0..5 => ContactState { stick_ratio: 1.0, ..Default::default() },
        5..15 => ContactState { normal_n: normal_n * (f - 4) as f64 / 10.0, stick_ratio: 1.0, ..Default::default() },
        15..40 => stuck(0.8 * MU * normal_n * (f - 15) as f64 / 25.0),
        _ => ContactState {
            normal_n,
            shear_n: MU * normal_n,
            stick_ratio: 0.0,
            slipping: true,
            slip_disp_m: slide_m * (f - 39) as f64,
        },
    }
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let arg = |k: usize, default: f64| std::env::args().nth(k).map_or(default, |s| s.parse().expect("a number"));
    let (normal_n, slide_m, tremor_n) = (arg(1, 4.0), arg(2, 0.1) * 1e-3, arg(3, 0.0));
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let load = |e: sixthfinger::perception::model::ModelError| -> ! { panic!("{e}") };
    println!("{normal_n} N, sliding {} mm a frame, tremor {tremor_n} N; medians per phase", slide_m * 1e3);
    println!("| indenter | phase | touch CNN | touch baseline | GRU | clip transformer | fused | slip baseline | frame change |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (k, indenter) in
        [Indenter::Sphere, Indenter::Cylinder, Indenter::Box, Indenter::Textured].into_iter().enumerate()
    {
        let mut renderer = GelRenderer::new(1 + k as u64);
        renderer.indenter = indenter;
        let mut touch = LearnedTouch::load(&dir.join("touch.onnx")).unwrap_or_else(|e| load(e));
        let mut gru = LearnedSlip::load(&dir.join("slip.onnx")).unwrap_or_else(|e| load(e));
        let mut clip = WindowSlip::load(&dir.join("slip_timesformer.onnx")).unwrap_or_else(|e| load(e));
        let (mut diff, mut flow, mut features) = (DiffTouch::new(), MarkerFlowSlip::new(), SlipFeatures::new());
        // Per phase, per column: the frames' values.
        let mut rows = vec![vec![Vec::new(); 7]; PHASES.len()];
        for f in 0..STARTS[PHASES.len()] {
            let mut rgb = vec![0u8; 320 * 240 * 3];
            renderer.render(&script(f, normal_n, slide_m, tremor_n), f as f64 / 25.0, &mut rgb);
            let frame = Frame { seq: f as u64, captured: Instant::now(), width: 320, height: 240, rgb, truth: None };
            // Frame 1 is the untouched reference, as the controller takes it at Start.
            if f == 1 {
                touch.set_reference(&frame);
                diff.set_reference(&frame);
                gru.reset();
                clip.reset();
                flow.reset();
                features.reset(&frame);
            }
            if f < 1 {
                continue;
            }
            let (g, c) = (gru.slip_probability(&frame), clip.slip_probability(&frame));
            let values = [
                touch.touch_probability(&frame),
                diff.touch_probability(&frame),
                g,
                c,
                FusedSlip::rate(g, gru.is_sure(g), c),
                flow.slip_probability(&frame),
                features.push(&frame)[11],
            ];
            let phase = STARTS.iter().rposition(|s| *s <= f).expect("frame 1 on");
            for (column, v) in rows[phase].iter_mut().zip(values) {
                column.push(v);
            }
        }
        for (phase, columns) in PHASES.iter().zip(rows.iter_mut()) {
            let m: Vec<String> = columns.iter_mut().map(|c| format!("{:.2}", median(c))).collect();
            println!("| {indenter:?} | {phase} | {} |", m.join(" | "));
        }
    }
}
