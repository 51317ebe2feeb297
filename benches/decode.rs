//! One GelSight Mini frame (3280×2464 MJPEG, built from a real frame scaled up, quality 90) to the
//! 320×240 working image: the quarter-size decoder (`sensor/jpeg/`) on one core, and on two
//! (the frame cut into pieces, or at its restart markers where it carries them), against
//! jpeg-decoder's 1/4 scaling and a full decode, crop and resize with the `image` crate, in the
//! same run; with `--features bench-turbojpeg`
//! (needs Debian's libturbojpeg0-dev) also libjpeg-turbo at 1/4 and 1/8, the floor of a serial
//! decoder. Latency is one frame alone; throughput is frames per second with the two cores kept
//! busy (two frames at once, or one frame's pieces or intervals on both).
//!
//! Run: `cargo bench --bench decode`. Targets: ≥ 25 fps with two cores, ≤ 20 ms latency (median).

#[path = "../tests/common/camera_jpeg.rs"]
mod camera_jpeg;

#[path = "common/report.rs"]
mod report;
#[path = "common/timing.rs"]
mod timing;
use report::Report;
use timing::times_ms;

use sixthfinger::sensor::decode::{decode_frame_on, decode_scaled};
use std::time::Instant;

const RUNS: usize = 31;

/// Frames per second of `decode` run back to back on `streams` threads at once.
fn throughput(streams: usize, decode: impl Fn() + Sync) -> f64 {
    let per_stream = 16;
    let t = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..streams {
            s.spawn(|| (0..per_stream).for_each(|_| decode()));
        }
    });
    (streams * per_stream) as f64 / t.elapsed().as_secs_f64()
}

fn main() {
    let plain = camera_jpeg::camera_jpeg();
    // A restart marker after every row of MCUs (205 of 16×16 pixels), as camera encoders do.
    let restarts = camera_jpeg::camera_jpeg_with_restarts(205);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "3280×2464 JPEG ({} kB; {} kB with restart markers) → 320×240 RGB, {cores} cores, {RUNS} runs",
        plain.len() / 1024,
        restarts.len() / 1024
    );
    let mut out = vec![0u8; 320 * 240 * 3];
    let full_image = camera_jpeg::full_decode_resize(&plain);
    let mut check = |jpeg: &[u8], threads: usize| {
        decode_frame_on(jpeg, &mut out, threads).unwrap();
        camera_jpeg::psnr(&out, &full_image)
    };
    let agreement = [check(&plain, 1), check(&restarts, 2)];
    decode_scaled(&plain, &mut out).unwrap();
    let before = camera_jpeg::psnr(&out, &full_image);

    let mut buf = vec![0u8; 320 * 240 * 3];
    let q1 = times_ms(RUNS, || decode_frame_on(&plain, &mut buf, 1).unwrap());
    let q1b = times_ms(RUNS, || decode_frame_on(&plain, &mut buf, 2).unwrap());
    let q2 = times_ms(RUNS, || decode_frame_on(&restarts, &mut buf, 2).unwrap());
    let jd = times_ms(RUNS, || decode_scaled(&plain, &mut buf).unwrap());
    let full = times_ms(11, || {
        camera_jpeg::full_decode_resize(&plain);
    });

    let one = |jpeg: &[u8], threads: usize| {
        let mut o = vec![0u8; 320 * 240 * 3];
        decode_frame_on(jpeg, &mut o, threads).unwrap();
    };
    let t_plain = throughput(2, || one(&plain, 1));
    let t_pieces = throughput(1, || one(&plain, 2));
    let t_dri = throughput(1, || one(&restarts, 2));
    let t_before = throughput(2, || {
        let mut o = vec![0u8; 320 * 240 * 3];
        decode_scaled(&plain, &mut o).unwrap();
    });

    let mut report = Report::new(
        "decode",
        "cargo bench --bench decode",
        &["one 3280×2464 frame → 320×240", "median", "p99", "frames/s, both cores busy", "against a full decode"],
    );
    let fps = |f: f64| format!("{f:.1}");
    let db = |d: f64| format!("{d:.1} dB");
    report.timing("quarter decoder, 1 thread (2 frames at once)", &q1, &[fps(t_plain), db(agreement[0])]);
    report.timing("quarter decoder, no markers, 2 pieces on 2 threads", &q1b, &[fps(t_pieces), db(agreement[0])]);
    report.timing("quarter decoder, restart intervals on 2 threads", &q2, &[fps(t_dri), db(agreement[1])]);
    report.timing("jpeg-decoder at 1/4 + crop + box filter", &jd, &[fps(t_before), db(before)]);
    report.timing("full decode + crop + resize (image crate)", &full, &["—".into(), "the reference".into()]);
    #[cfg(feature = "bench-turbojpeg")]
    turbo(&plain, &mut report);
    let median = |ms: &[f64]| ms[ms.len() / 2];
    println!(
        "speed-up over jpeg-decoder at 1/4: {:.2}× on one thread, {:.2}× in pieces on two, {:.2}× with restart markers on two",
        median(&jd) / median(&q1),
        median(&jd) / median(&q1b),
        median(&jd) / median(&q2),
    );
    report.write();
}

/// libjpeg-turbo through the `turbojpeg` crate (TurboJPEG 2 API: it scales to fit the
/// destination), decode only.
#[cfg(feature = "bench-turbojpeg")]
fn turbo(jpeg: &[u8], report: &mut Report) {
    let mut dec = turbojpeg::Decompressor::new().unwrap();
    for den in [4, 8] {
        let (w, h) = (3280 / den, 2464 / den);
        let mut img = turbojpeg::Image {
            pixels: vec![0u8; 3 * w * h],
            width: w,
            pitch: 3 * w,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        report.timing(
            &format!("libjpeg-turbo at 1/{den}, decode only (no crop, no filter)"),
            &times_ms(RUNS, || dec.decompress(jpeg, img.as_deref_mut()).unwrap()),
            &["—".into(), "—".into()],
        );
    }
}
