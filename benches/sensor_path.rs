//! The simulator's render time per frame (one core, each indenter) and the recording writer's
//! throughput, against baselines measured in the same run: a plain copy of a frame (the floor of
//! any renderer) and writing the raw RGB frames without JPEG (the disk's share of recording).
//!
//! Run: `cargo bench --bench sensor_path`. Targets: render ≤ 4 ms per frame; recording well above
//! the camera's 25 fps.

#[path = "common/report.rs"]
mod report;
#[path = "common/timing.rs"]
mod timing;
use report::{ms, Report};
use timing::median_ms;

use sixthfinger::sensor::recording::{Meta, RecordingWriter};
use sixthfinger::sensor::Frame;
use sixthfinger::sim::gel::{GelRenderer, Indenter};
use sixthfinger::sim::physics::ContactState;
use std::io::Write;
use std::time::Instant;

fn main() {
    let mut out = vec![0u8; 320 * 240 * 3];
    let src = vec![7u8; 320 * 240 * 3];
    let copy = median_ms(501, || {
        out.copy_from_slice(std::hint::black_box(&src));
    });
    let mut report = Report::new(
        "sensor_path",
        "cargo bench --bench sensor_path",
        &["simulated 320×240 frame, one core", "median", "against the baseline"],
    );
    report.row(vec!["baseline: copying one frame".into(), ms(copy), "1×".into()]);
    let pressed = ContactState { normal_n: 4.0, shear_n: 1.5, stick_ratio: 0.6, ..Default::default() };
    let sliding =
        ContactState { normal_n: 4.0, shear_n: 1.9, slipping: true, slip_disp_m: 0.001, ..Default::default() };
    let mut worst: f64 = 0.0;
    for (name, indenter, c) in [
        ("untouched", Indenter::Sphere, ContactState::default()),
        ("sphere, incipient slip", Indenter::Sphere, pressed),
        ("sphere, gross slip", Indenter::Sphere, sliding),
        ("cylinder", Indenter::Cylinder, pressed),
        ("flat box", Indenter::Box, pressed),
        ("textured sphere", Indenter::Textured, pressed),
    ] {
        let mut r = GelRenderer::new(1);
        r.indenter = indenter;
        let mut t = 0.0;
        let ms = median_ms(301, || {
            t += 0.04;
            r.render(&c, t, &mut out);
        });
        worst = worst.max(ms);
        report.row(vec![format!("render: {name}"), report::ms(ms), format!("{:.0}× the copy", ms / copy)]);
    }
    println!("  slowest: {worst:.3} ms per frame (target ≤ 4 ms)");

    // Recording: 250 frames (10 s at 25 fps) of a sliding contact.
    let dir = tempfile::tempdir().unwrap();
    let mut r = GelRenderer::new(2);
    let frames: Vec<Frame> = (0..250)
        .map(|i| {
            let mut rgb = vec![0u8; 320 * 240 * 3];
            let c = ContactState { slip_disp_m: i as f64 * 1e-4, ..sliding };
            r.render(&c, i as f64 / 25.0, &mut rgb);
            Frame { seq: i, captured: Instant::now(), width: 320, height: 240, rgb, truth: None }
        })
        .collect();
    let runs = 5;
    let mut rec_ms = Vec::new();
    let mut raw_ms = Vec::new();
    let mut bytes = 0;
    for k in 0..runs {
        let t = Instant::now();
        let mut w =
            RecordingWriter::create(&dir.path().join(format!("r{k}")), Meta::new("bench", 320, 240, 25.0)).unwrap();
        for f in &frames {
            w.push(f, Some(&serde_json::json!({"seq": f.seq, "state": "holding", "touch": 0.9, "slip": 0.1}))).unwrap();
        }
        let done = w.finish().unwrap();
        rec_ms.push(t.elapsed().as_secs_f64() * 1e3);
        bytes = std::fs::metadata(done.join("frames.mjpeg")).unwrap().len();
        let t = Instant::now();
        let mut raw = std::io::BufWriter::new(std::fs::File::create(dir.path().join(format!("raw{k}"))).unwrap());
        for f in &frames {
            raw.write_all(&f.rgb).unwrap();
        }
        raw.into_inner().unwrap().sync_data().unwrap();
        raw_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    rec_ms.sort_by(f64::total_cmp);
    raw_ms.sort_by(f64::total_cmp);
    let (rec, raw) = (rec_ms[runs / 2], raw_ms[runs / 2]);
    let fps = 250.0 / (rec / 1e3);
    report.row(vec!["baseline: 250 raw RGB frames to disk + fsync (230 kB a frame)".into(), ms(raw), "1×".into()]);
    report.row(vec![
        format!(
            "recording writer, 250 frames (JPEG q92, index, telemetry, fsync; {:.0} kB a frame)",
            bytes as f64 / 250.0 / 1024.0
        ),
        ms(rec),
        format!("{fps:.0} frames/s, {:.1}× real time", fps / 25.0),
    ]);
    report.write();
}
