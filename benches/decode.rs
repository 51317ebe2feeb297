//! One GelSight Mini frame (3280×2464 MJPEG, built from a real frame scaled up, quality 90) to the
//! 320×240 working image on one core: our reduced-scale decode against a full decode + crop +
//! resize with the `image` crate, in the same run.
//!
//! Run: `cargo bench --bench decode`. Target: ≥ 25 fps and ≤ 8 ms CPU per frame.

#[path = "../tests/common/camera_jpeg.rs"]
mod camera_jpeg;

#[path = "common/timing.rs"]
mod timing;
use timing::median_ms;

use sixthfinger::sensor::decode::decode_frame;

fn main() {
    let jpeg = camera_jpeg::camera_jpeg();
    let mut out = vec![0u8; 320 * 240 * 3];
    decode_frame(&jpeg, &mut out).unwrap();
    let ours = median_ms(31, || decode_frame(&jpeg, &mut out).unwrap());
    let full = median_ms(11, || {
        camera_jpeg::full_decode_resize(&jpeg);
    });
    let agreement = camera_jpeg::psnr(&out, &camera_jpeg::full_decode_resize(&jpeg));
    println!("3280×2464 JPEG ({} kB) → 320×240 RGB, one core, median of runs", jpeg.len() / 1024);
    println!("reduced-scale decode (jpeg-decoder 1/4 + crop + box filter): {ours:.2} ms = {:.1} fps", 1e3 / ours);
    println!("full decode + crop + resize (image crate):                    {full:.2} ms = {:.1} fps", 1e3 / full);
    println!("speed-up: {:.1}×; the two working images agree to {agreement:.1} dB PSNR", full / ours);
}
