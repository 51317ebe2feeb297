//! What the camera's path does to a detector's first look at a slip: the frames of a recorded
//! closed-loop run rated three ways, the same frames in the same order: as recorded; scaled up to
//! the camera's 3280×2464 and brought back to the working image by the decoder's own arithmetic
//! (4×4 means, then its crop and boxes) without compression; and through the camera's path
//! (encoded as its MJPEG, decoded by the service's decoder). For every slip onset in the ground
//! truth it prints the slip rating of the first frame that shows the slip each way (`S`: sure,
//! the gate turns on at that frame) and the imprint's step over the markers there, then how many
//! were sure each way, and the two slip features that move most: the image's change from frame
//! to frame over every frame, and the imprint's step at the onsets (docs/evaluation.md, "The
//! camera's compression and the first look at a slip").
//!
//! Run: `cargo run --release --example camera_path_onsets -- DIR [DETECTOR]`, with `DIR` a
//! dataset recorded on ready frames (`sixthfinger eval closed-loop --record DIR`, without
//! `--real-path`) and `DETECTOR` a `--detector` name (default `fused`). Each frame's encoding
//! takes about 0.15 s.

use sixthfinger::domain::settings::GraspSettings;
use sixthfinger::perception::features::{SlipFeatures, NAMES};
use sixthfinger::perception::Percept;
use sixthfinger::sensor::decode::{crop_resize, decode_frame, CROP};
use sixthfinger::sensor::import::{read_labels, VideoFrames};
use sixthfinger::sensor::{Frame, FRAME_HEIGHT, FRAME_WIDTH};
use sixthfinger::sim::tactile::{camera_mjpeg, upscale, CAMERA_HEIGHT, CAMERA_WIDTH};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The frames of one video, and per frame whether the object was in contact and slipping.
fn read(video: &Path) -> (Vec<Frame>, Vec<(bool, bool)>) {
    let truth = video.with_extension("truth.csv");
    let truth = std::fs::read_to_string(&truth).unwrap_or_else(|e| panic!("{}: {e}", truth.display()));
    let truth = truth
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[1] == "1", f[2] == "1")
        })
        .collect();
    let mut video = VideoFrames::open(video).unwrap_or_else(|e| panic!("{}: {e}", video.display()));
    let mut frames = Vec::new();
    let blank = |seq| Frame {
        seq,
        captured: Instant::now(),
        width: FRAME_WIDTH,
        height: FRAME_HEIGHT,
        rgb: vec![0; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize],
        truth: None,
    };
    let mut frame = blank(0);
    while video.next_into(&mut frame.rgb).expect("the video reads") {
        let next = blank(frame.seq + 1);
        frames.push(std::mem::replace(&mut frame, next));
    }
    (frames, truth)
}

/// The detectors' percepts and the slip features of `frames`, from a reset at the first.
fn rate(detector: &str, frames: &[Frame], settings: &GraspSettings) -> (Vec<Percept>, Vec<[f32; NAMES.len()]>) {
    let mut perception =
        sixthfinger::eval::perception(detector, &sixthfinger::eval::default_models_dir()).expect("the detectors load");
    let mut features = SlipFeatures::new();
    perception.reset(&frames[0]);
    features.reset(&frames[0]);
    let percepts = frames.iter().map(|f| perception.process(f, settings.touch_threshold, settings.slip_threshold));
    (percepts.collect(), frames.iter().map(|f| features.push(f)).collect())
}

/// What the camera's path makes of `rgb` without its compression: the camera's frame as
/// `camera_mjpeg` scales it up, each 4×4 square averaged as the decoder's quarter decode averages
/// it, then its crop and boxes.
fn scaled(rgb: &[u8]) -> Vec<u8> {
    let (w, h) = (CAMERA_WIDTH, CAMERA_HEIGHT);
    let (x0, y0) = ((w as f64 * CROP).round() as usize, (h as f64 * CROP).round() as usize);
    let big = upscale(rgb, FRAME_WIDTH as usize, FRAME_HEIGHT as usize, w, h, (x0, y0, w - 2 * x0, h - 2 * y0));
    let (qw, qh) = (w / 4, h / 4);
    let mut quarter = vec![0u8; qw * qh * 3];
    for (i, q) in quarter.iter_mut().enumerate() {
        let (x, y, k) = (i / 3 % qw, i / 3 / qw, i % 3);
        let sum: u32 = (0..16).map(|d| big[((4 * y + d / 4) * w + 4 * x + d % 4) * 3 + k] as u32).sum();
        *q = ((sum + 8) / 16) as u8;
    }
    let mut out = vec![0u8; rgb.len()];
    crop_resize(&quarter, qw as u32, qh as u32, 3, &mut out).expect("the quarter covers the working image");
    out
}

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f32::NAN)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let Some(dir) = args.next().map(PathBuf::from) else {
        eprintln!("usage: camera_path_onsets DIR [DETECTOR] (DIR: recorded by `eval closed-loop --record`)");
        std::process::exit(2);
    };
    let detector = args.next().unwrap_or_else(|| "fused".into());
    let rows = read_labels(&dir.join("grasps.csv")).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let settings = GraspSettings::default();
    let feature = |name: &str| NAMES.iter().position(|n| *n == name).expect("a feature's name");
    let (change, imprint) = (feature("image_change"), feature("imprint_motion"));
    let (mut onsets, mut sure, mut slip) = (0, [0; 3], [0.0f32; 3]);
    let (mut changes, mut steps) = ([vec![], vec![], vec![]], [vec![], vec![], vec![]]);
    println!("{detector}: the first frame of each slip, as recorded | scaled, not compressed | the camera's path");
    for (_, path) in rows.iter().flat_map(|r| &r.videos) {
        let video = dir.join(path);
        let (recorded, truth) = read(&video);
        if recorded.is_empty() {
            continue;
        }
        let through = |f: &dyn Fn(&[u8]) -> Vec<u8>| -> Vec<Frame> {
            recorded.iter().map(|r| Frame { rgb: f(&r.rgb), ..r.clone() }).collect()
        };
        let camera = |rgb: &[u8]| {
            let mut out = vec![0u8; rgb.len()];
            decode_frame(&camera_mjpeg(rgb), &mut out).expect("the camera's frame decodes");
            out
        };
        let ways = [recorded.clone(), through(&scaled), through(&camera)];
        let rated = ways.map(|frames| rate(&detector, &frames, &settings));
        for (way, (_, features)) in rated.iter().enumerate() {
            changes[way].extend(features.iter().map(|f| f[change]));
        }
        for k in 1..recorded.len().min(truth.len()) {
            let ((contact, slipping), (_, was)) = (truth[k], truth[k - 1]);
            if !(contact && slipping && !was) {
                continue;
            }
            onsets += 1;
            let said: Vec<String> = rated
                .iter()
                .enumerate()
                .map(|(way, (percepts, features))| {
                    let p = &percepts[k];
                    sure[way] += p.sure as usize;
                    slip[way] += p.slip;
                    steps[way].push(features[k][imprint]);
                    format!(
                        "{:.2}{} (imprint {:.2} px)",
                        p.slip,
                        if p.sure { " S" } else { "  " },
                        features[k][imprint]
                    )
                })
                .collect();
            println!("  {path} frame {k}: {}", said.join(" | "));
        }
    }
    let n = onsets.max(1) as f32;
    let said = |v: [f32; 3], unit: &str| v.map(|x| format!("{x:.3}{unit}")).join(" | ");
    println!("{onsets} onsets; sure on their first frame: {}", sure.map(|n| n.to_string()).join(" | "));
    println!("mean slip rating there: {}", said(slip.map(|s| s / n), ""));
    println!("median image_change, every frame: {}", said(changes.map(median), ""));
    println!("median imprint_motion at the onsets: {}", said(steps.map(median), " px"));
}
