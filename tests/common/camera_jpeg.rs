//! A GelSight Mini MJPEG frame for tests and benchmarks: the real 320×240 fixture frame scaled up
//! to the camera's 3280×2464 and JPEG-encoded at quality 90, like the camera's own frames.

use image::imageops::FilterType;

pub const CAMERA_WIDTH: u32 = 3280;
pub const CAMERA_HEIGHT: u32 = 2464;

pub fn camera_jpeg() -> Vec<u8> {
    camera_jpeg_with_restarts(0)
}

/// The same frame with a restart marker every `interval` MCUs (0: none).
pub fn camera_jpeg_with_restarts(interval: u16) -> Vec<u8> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/gelsight/frame.png");
    let small = image::open(path).expect("fixture frame").to_rgb8();
    let big = image::imageops::resize(&small, CAMERA_WIDTH, CAMERA_HEIGHT, FilterType::CatmullRom);
    let mut out = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut out, 90);
    if interval > 0 {
        encoder.set_restart_interval(interval);
    }
    encoder
        .encode(big.as_raw(), CAMERA_WIDTH as u16, CAMERA_HEIGHT as u16, jpeg_encoder::ColorType::Rgb)
        .expect("encode");
    out
}

/// The baseline: a full decode with the `image` crate, the same crop, and a resize.
pub fn full_decode_resize(jpeg: &[u8]) -> Vec<u8> {
    let full = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg).expect("decode").to_rgb8();
    let (w, h) = full.dimensions();
    let (x0, y0) = ((w as f64 * 0.15).round() as u32, (h as f64 * 0.15).round() as u32);
    let crop = image::imageops::crop_imm(&full, x0, y0, w - 2 * x0, h - 2 * y0).to_image();
    image::imageops::resize(&crop, 320, 240, FilterType::Triangle).into_raw()
}

/// Peak signal-to-noise ratio of two RGB8 images, dB.
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>() / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}
