//! The reduced-scale decode of a camera frame against a full decode + resize of the same JPEG:
//! the cheap path must give the same working image, within a PSNR bound.

#[path = "common/camera_jpeg.rs"]
mod camera_jpeg;

use sixthfinger::sensor::decode::decode_frame;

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
