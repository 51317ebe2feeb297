//! The reduced-scale decode of a camera frame against a full decode + resize of the same JPEG:
//! the cheap path must give the same working image, within a PSNR bound.

#[path = "common/camera_jpeg.rs"]
mod camera_jpeg;
#[path = "common/ffmpeg.rs"]
mod ffmpeg;

use sixthfinger::sensor::decode::{decode_frame, decode_frame_on, decode_scaled};

#[test]
fn reduced_scale_decode_matches_full_decode_and_resize() {
    let jpeg = camera_jpeg::camera_jpeg();
    let mut ours = vec![0u8; 320 * 240 * 3];
    decode_frame(&jpeg, &mut ours).unwrap();
    let reference = camera_jpeg::full_decode_resize(&jpeg);
    let db = camera_jpeg::psnr(&ours, &reference);
    eprintln!("PSNR of the 1/4-scale decode against full decode + resize: {db:.1} dB ({} kB JPEG)", jpeg.len() / 1024);
    assert!(db >= 35.0, "PSNR {db:.1} dB");
    // And both still look like the fixture (a sanity bound: not all grey, not shifted).
    let fixture =
        image::open(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/gelsight/frame.png")).unwrap().to_rgb8();
    let cropped = image::imageops::crop_imm(&fixture, 48, 36, 224, 168).to_image();
    let expected = image::imageops::resize(&cropped, 320, 240, image::imageops::FilterType::Triangle).into_raw();
    let db = camera_jpeg::psnr(&ours, &expected);
    assert!(db >= 25.0, "the decoded frame shows the fixture's centre: {db:.1} dB");
}

#[test]
fn a_truncated_frame_is_an_error() {
    let mut jpeg = camera_jpeg::camera_jpeg();
    jpeg.truncate(200);
    let mut out = vec![0u8; 320 * 240 * 3];
    assert!(decode_frame(&jpeg, &mut out).is_err());
}

#[test]
fn restart_markers_pieces_and_threads_change_nothing_and_the_old_path_agrees() {
    let plain = camera_jpeg::camera_jpeg();
    let marked = camera_jpeg::camera_jpeg_with_restarts(205);
    let decode = |jpeg: &[u8], threads: usize| {
        let mut out = vec![0u8; 320 * 240 * 3];
        decode_frame_on(jpeg, &mut out, threads).unwrap();
        out
    };
    let one = decode(&plain, 1);
    // The same coefficients, cut into intervals: the same image, however many threads. Without
    // markers, the frame cut into pieces decoded at once: the same image too.
    for threads in [1, 2, 4] {
        assert!(decode(&marked, threads) == one, "{threads} threads");
        assert!(decode(&plain, threads) == one, "{threads} pieces");
    }
    let mut before = vec![0u8; 320 * 240 * 3];
    decode_scaled(&plain, &mut before).unwrap();
    let db = camera_jpeg::psnr(&one, &before);
    eprintln!("quarter decoder against jpeg-decoder at 1/4: {db:.1} dB");
    assert!(db >= 40.0, "{db:.1} dB");
}

/// Each frame of a real GelSight Mini slip recording, scaled up to the camera's size and encoded
/// as its MJPEG would be: through the quarter decoder the learned detectors decide as they do
/// through jpeg-decoder's 1/4 scaling (the decoder before it), and the baseline strays no further
/// from its decisions on the recorded frames.
#[test]
fn the_detectors_decide_alike_on_frames_from_either_decoder() {
    use image::imageops::FilterType;
    use sixthfinger::perception::Percept;
    use sixthfinger::sensor::Frame;
    use std::time::Instant;
    if !ffmpeg::have_ffmpeg() {
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let video = root.join("tests/fixtures/gelsight/slip_set/blue_box/g02/camera_2.avi");
    let frames = sixthfinger::sensor::import::VideoFrames::open(&video).unwrap().read_frames(40).unwrap();
    assert_eq!(frames.len(), 40);
    let (mut quarter, mut before) = (Vec::new(), Vec::new());
    for f in &frames {
        let small = image::RgbImage::from_raw(f.width, f.height, f.rgb.clone()).unwrap();
        let big = image::imageops::resize(&small, 3280, 2464, FilterType::Triangle);
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 90)
            .encode(big.as_raw(), 3280, 2464, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        let frame = |rgb| Frame { seq: f.seq, captured: Instant::now(), width: 320, height: 240, rgb, truth: None };
        let (mut a, mut b) = (vec![0u8; 320 * 240 * 3], vec![0u8; 320 * 240 * 3]);
        decode_frame_on(&jpeg, &mut a, 2).unwrap();
        decode_scaled(&jpeg, &mut b).unwrap();
        quarter.push(frame(a));
        before.push(frame(b));
    }
    let models = root.join("models");
    for detector in ["baseline", "fused"] {
        let run = |frames: &[Frame]| {
            let mut p = sixthfinger::eval::perception(detector, &models).unwrap();
            p.reset(&frames[0]);
            frames.iter().map(|f| p.process(f, 0.5, 0.5)).collect::<Vec<_>>()
        };
        let (ours, theirs, original) = (run(&quarter), run(&before), run(&frames));
        // The frames as recorded (320×240, what the detectors learned from) decide; each decoder
        // is scored by the frames on which it decides otherwise.
        let differ = |v: &[Percept]| {
            v.iter().zip(&original).filter(|(a, b)| (a.in_contact, a.slipping) != (b.in_contact, b.slipping)).count()
        };
        let worst = |v: &[Percept]| {
            v.iter()
                .zip(&original)
                .map(|(a, b)| (a.slip - b.slip).abs().max((a.touch - b.touch).abs()))
                .fold(0f32, f32::max)
        };
        eprintln!(
            "{detector}: decisions unlike the recorded frames' on {} of 40 frames with the quarter decoder \
             (probabilities off by at most {:.3}), {} with jpeg-decoder at 1/4 ({:.3})",
            differ(&ours),
            worst(&ours),
            differ(&theirs),
            worst(&theirs)
        );
        let apart =
            ours.iter().zip(&theirs).filter(|(a, b)| (a.in_contact, a.slipping) != (b.in_contact, b.slipping)).count();
        eprintln!("{detector}: the two decoders' decisions differ on {apart} of 40 frames");
        if detector == "fused" {
            // The detectors a real sensor runs ("auto"): not one decision may change.
            assert_eq!(apart, 0, "fused: the decoders' decisions differ");
        } else {
            // The baseline's marker-flow rating swings between 0.05 and 0.98 from one real frame
            // to the next, so any change of pixels flips a few frames: it must not stray further
            // from the recorded frames' decisions than a frame or two.
            assert!(differ(&ours) <= differ(&theirs) + 2, "baseline: the quarter decoder strays further");
        }
    }
}
