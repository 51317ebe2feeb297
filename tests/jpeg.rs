//! The quarter-size JPEG decoder (`sensor::jpeg`) against an independent one: `jpeg-decoder`'s
//! own 1/4-scale output of the same generated frames, for each chroma sampling the camera or a
//! recording may use, with and without restart markers, at sizes that are no multiple of a
//! block; and what it does with frames cut short, damaged or of a kind it leaves to others.

#[path = "common/picture.rs"]
mod picture;

use jpeg_encoder::{ColorType, Encoder, SamplingFactor};
use picture::picture;
use sixthfinger::sensor::jpeg::{self, DecodeError, Unsupported};

/// `picture` as a JPEG: colour at `sampling`, or grey where it is `None`.
fn encode(w: usize, h: usize, sampling: Option<SamplingFactor>, restart: u16, progressive: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut e = Encoder::new(&mut out, 90);
    if restart > 0 {
        e.set_restart_interval(restart);
    }
    e.set_progressive(progressive);
    let rgb = picture(w, h);
    match sampling {
        Some(s) => {
            e.set_sampling_factor(s);
            e.encode(&rgb, w as u16, h as u16, ColorType::Rgb).unwrap();
        }
        None => {
            let grey: Vec<u8> = rgb.chunks_exact(3).map(|p| p[1]).collect();
            e.encode(&grey, w as u16, h as u16, ColorType::Luma).unwrap();
        }
    }
    out
}

/// `jpeg-decoder` at 1/4 scale: its width, height, channels and pixels.
fn reference(jpeg: &[u8]) -> (usize, usize, usize, Vec<u8>) {
    let mut d = jpeg_decoder::Decoder::new(jpeg);
    d.read_info().unwrap();
    let info = d.info().unwrap();
    let (w, h) = d.scale(info.width.div_ceil(4), info.height.div_ceil(4)).unwrap();
    let pixels = d.decode().unwrap();
    let channels = pixels.len() / (w as usize * h as usize);
    (w as usize, h as usize, channels, pixels)
}

/// Peak signal-to-noise ratio (dB) and the largest difference over the samples of `a` and `b`.
fn compare(a: &[u8], b: &[u8]) -> (f64, u8) {
    assert_eq!(a.len(), b.len());
    let mse = a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum::<f64>() / a.len() as f64;
    let worst = a.iter().zip(b).map(|(&x, &y)| x.abs_diff(y)).max().unwrap_or(0);
    (10.0 * (255.0f64.powi(2) / mse.max(1e-9)).log10(), worst)
}

#[test]
fn each_sampling_restart_and_odd_size_matches_jpeg_decoders_quarter_scale() {
    let samplings = [
        ("4:2:0", Some(SamplingFactor::F_2_2)),
        ("4:2:2", Some(SamplingFactor::F_2_1)),
        ("4:4:4", Some(SamplingFactor::F_1_1)),
        ("4:4:0", Some(SamplingFactor::F_1_2)),
        ("grey", None),
    ];
    for (name, sampling) in samplings {
        for (w, h) in [(256, 192), (333, 217), (97, 41)] {
            for restart in [0, 1, 7] {
                for threads in [1, 3] {
                    let case = format!("{name} {w}×{h}, restart every {restart} MCUs, {threads} threads");
                    let bytes = encode(w, h, sampling, restart, false);
                    let ours = jpeg::decode(&bytes, threads, (0, 0)).unwrap_or_else(|e| panic!("{case}: {e}"));
                    let (rw, rh, rc, theirs) = reference(&bytes);
                    assert_eq!((ours.width(), ours.rows(), ours.channels()), (rw, rh, rc), "{case}");
                    let (psnr, worst) = compare(&ours.pixels(), &theirs);
                    // The two differ only in how a block's 2×2 outputs weigh its frequencies (exact
                    // quadrant means here, a 4-point IDCT of the lowest ones there) and round.
                    assert!(psnr > 36.0 && worst < 32, "{case}: {psnr:.1} dB, worst {worst}");
                }
            }
        }
    }
}

#[test]
fn a_frame_cut_short_anywhere_is_a_typed_error_never_a_panic() {
    let bytes = encode(120, 88, Some(SamplingFactor::F_2_2), 3, false);
    for len in (0..bytes.len() - 2).step_by(7) {
        match jpeg::decode(&bytes[..len], 2, (0, 0)) {
            Err(DecodeError::NotJpeg) => assert!(len < 2, "cut at {len}"),
            Err(DecodeError::Truncated(_) | DecodeError::Corrupt(_)) => {}
            Err(e) => panic!("cut at {len}: {e:?}"),
            Ok(_) => panic!("cut at {len} of {} decoded", bytes.len()),
        }
    }
}

#[test]
fn damaged_bytes_give_an_image_of_the_right_size_or_a_typed_error() {
    let bytes = encode(160, 120, Some(SamplingFactor::F_2_1), 0, false);
    let mut errors = 0;
    for at in (2..bytes.len()).step_by(5) {
        for flip in [0x01u8, 0x80, 0xFF] {
            let mut damaged = bytes.clone();
            damaged[at] ^= flip;
            match jpeg::decode(&damaged, 2, (0, 0)) {
                Ok(image) => assert_eq!(image.pixels().len(), image.width() * image.rows() * image.channels()),
                Err(e) => {
                    errors += 1;
                    assert!(!e.to_string().is_empty());
                }
            }
        }
    }
    assert!(errors > 0, "no damage was noticed at all");
}

#[test]
fn progressive_and_other_kinds_are_refused_saying_which() {
    let progressive = encode(64, 48, Some(SamplingFactor::F_2_2), 0, true);
    let e = jpeg::decode(&progressive, 1, (0, 0)).err().expect("a progressive frame is refused");
    assert_eq!(e, DecodeError::Unsupported(Unsupported::Coding(0xC2)));
    assert!(e.to_string().contains("progressive"), "{e}");
    // jpeg-decoder, which the camera path falls back to, decodes it.
    assert_eq!(reference(&progressive).0, 16);

    let four_one_one = encode(64, 48, Some(SamplingFactor::F_4_1), 0, false);
    assert_eq!(jpeg::decode(&four_one_one, 1, (0, 0)).err(), Some(DecodeError::Unsupported(Unsupported::Sampling)));

    let small = encode(64, 48, Some(SamplingFactor::F_2_2), 0, false);
    assert_eq!(jpeg::decode(&small, 1, (17, 12)).err(), Some(DecodeError::Unsupported(Unsupported::TooSmall(64, 48))));
    assert_eq!(jpeg::decode(b"GIF89a", 1, (0, 0)).err(), Some(DecodeError::NotJpeg));
}
