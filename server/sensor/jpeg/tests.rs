use super::entropy::*;
use super::header::*;
use super::*;

#[path = "../../../tests/common/picture.rs"]
mod picture;
use picture::picture;

fn encode(rgb: &[u8], w: usize, h: usize, sampling: jpeg_encoder::SamplingFactor, restart: u16) -> Vec<u8> {
    let mut out = Vec::new();
    let mut e = jpeg_encoder::Encoder::new(&mut out, 90);
    e.set_sampling_factor(sampling);
    if restart > 0 {
        e.set_restart_interval(restart);
    }
    e.encode(rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb).unwrap();
    out
}

#[test]
fn the_one_lookup_of_a_code_and_its_value_agrees_with_reading_them_in_turn() {
    let jpeg = encode(&picture(64, 48), 64, 48, jpeg_encoder::SamplingFactor::F_2_1, 0);
    let frame = parse(&jpeg).unwrap();
    let (mut hits, mut misses) = (0, 0);
    for (dc, table) in frame.dc.iter().map(|t| (true, t)).chain(frame.ac.iter().map(|t| (false, t))) {
        let Some(table) = table else { continue };
        for i in 0..1u32 << FAST {
            // The FAST bits, then more, stuffed as entropy-coded data is.
            let lead = (i << (32 - FAST)) | (0x005A_5A5A >> FAST);
            let data: Vec<u8> = (lead.to_be_bytes().into_iter().chain([0x5A; 8]))
                .flat_map(|b| if b == 0xFF { vec![0xFF, 0] } else { vec![b] })
                .collect();
            let mut bits = Bits::new(&data, 0);
            let Ok(symbol) = bits.symbol(table) else { continue };
            let size = (symbol & 15) as u32;
            let value = bits.value(size);
            let taken = bits.position() as u32;
            let fits = taken <= FAST && !(dc && symbol > 11);
            let fast = table.fast_value[i as usize];
            assert_eq!(fast != 0, fits, "table entry {i:#x}: symbol {symbol:#x} in {taken} bits");
            if fits {
                assert_eq!((fast & 31, (fast >> 8) as u8, fast as i32 >> 16), (taken, symbol, value), "entry {i:#x}");
                hits += 1;
            } else {
                misses += 1;
            }
        }
    }
    assert!(hits > 1000 && misses > 0, "{hits} entries hit, {misses} missed");
}

/// The exact quarter of a full decode: each output the mean of a 4×4 square.
fn quarter_of_full(jpeg: &[u8]) -> (usize, usize, Vec<u8>) {
    let mut d = jpeg_decoder::Decoder::new(jpeg);
    let full = d.decode().unwrap();
    let info = d.info().unwrap();
    let (w, h) = (info.width as usize, info.height as usize);
    let (qw, qh) = (w.div_ceil(4), h.div_ceil(4));
    let mut out = vec![0u8; qw * qh * 3];
    for y in 0..qh {
        for x in 0..qw {
            for k in 0..3 {
                let (mut sum, mut n) = (0u32, 0u32);
                for yy in y * 4..(y * 4 + 4).min(h) {
                    for xx in x * 4..(x * 4 + 4).min(w) {
                        sum += full[(yy * w + xx) * 3 + k] as u32;
                        n += 1;
                    }
                }
                out[(y * qw + x) * 3 + k] = ((sum + n / 2) / n) as u8;
            }
        }
    }
    (qw, qh, out)
}

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>() / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

#[test]
fn the_quadrant_weights_average_the_full_inverse_dct() {
    // A block with one coefficient: the quadrant means of its full IDCT, by brute force.
    let idct = |u: usize, v: usize, x: usize, y: usize| {
        let c = |k: usize| if k == 0 { std::f64::consts::FRAC_1_SQRT_2 } else { 1.0 };
        let cos = |p: usize, k: usize| ((2 * p + 1) as f64 * k as f64 * std::f64::consts::PI / 16.0).cos();
        0.25 * c(u) * c(v) * cos(x, u) * cos(y, v)
    };
    let quant = [1u16; 64];
    let w = weights(&quant);
    for (k, &natural) in ZIGZAG.iter().enumerate() {
        let (v, u) = (natural as usize / 8, natural as usize % 8);
        for (q, &ours) in w[k].iter().enumerate() {
            let (ry, rx) = (q / 2, q % 2);
            let mean = (0..16).map(|p| idct(u, v, rx * 4 + p % 4, ry * 4 + p / 4)).sum::<f64>() / 16.0;
            let ours = ours as f64;
            assert!((mean - ours).abs() < 1e-6, "coefficient ({u},{v}) quadrant {q}: {mean} vs {ours}");
        }
    }
}

#[test]
fn matches_a_full_decode_averaged_down_for_each_sampling() {
    let (w, h) = (203, 157); // not a multiple of any MCU size
    let rgb = picture(w, h);
    for sampling in
        [jpeg_encoder::SamplingFactor::F_1_1, jpeg_encoder::SamplingFactor::F_2_1, jpeg_encoder::SamplingFactor::F_2_2]
    {
        let jpeg = encode(&rgb, w, h, sampling, 0);
        let q = decode(&jpeg, 1, (0, 0)).unwrap();
        let (qw, qh, reference) = quarter_of_full(&jpeg);
        assert_eq!((q.width(), q.height(), q.channels(), q.intervals), (qw, qh, 3, 1));
        let db = psnr(&q.pixels(), &reference);
        // jpeg-decoder's own 1/4 scaling, against the same exact quarter.
        let mut d = jpeg_decoder::Decoder::new(&jpeg[..]);
        d.read_info().unwrap();
        assert_eq!(d.scale(qw as u16, qh as u16).unwrap(), (qw as u16, qh as u16));
        let theirs = psnr(&d.decode().unwrap(), &reference);
        eprintln!("{sampling:?}: {db:.1} dB (jpeg-decoder at 1/4: {theirs:.1} dB)");
        // 4:4:4 differs only by rounding; with subsampled chroma both decoders stray from
        // the exact quarter where the colour changes sharply, by how they upsample it.
        assert!(db >= 45.0 || db >= theirs - 1.0, "{sampling:?}: {db:.1} dB against {theirs:.1}");
    }
}

#[test]
fn restart_intervals_decode_alike_on_any_number_of_threads() {
    let (w, h) = (480, 360);
    let rgb = picture(w, h);
    let plain = decode(&encode(&rgb, w, h, jpeg_encoder::SamplingFactor::F_2_2, 0), 1, (0, 0)).unwrap();
    for restart in [1u16, 7, 30] {
        let jpeg = encode(&rgb, w, h, jpeg_encoder::SamplingFactor::F_2_2, restart);
        for threads in [1, 2, 3, 8] {
            let q = decode(&jpeg, threads, (0, 0)).unwrap();
            assert_eq!(q.intervals, (30 * 23usize).div_ceil(restart as usize));
            assert!(q.pixels() == plain.pixels(), "restart {restart}, {threads} threads");
        }
    }
}

/// `picture` with noise, which JPEG codes densely.
fn large_rgb(w: usize, h: usize) -> Vec<u8> {
    let mut rgb = picture(w, h);
    let mut rng = 7u32;
    for v in &mut rgb {
        rng = rng.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        *v = v.saturating_add((rng >> 28) as u8);
    }
    rgb
}

/// A frame large enough to be cut into pieces.
fn large(sampling: jpeg_encoder::SamplingFactor, gray: bool) -> Vec<u8> {
    let (w, h) = (1200, 900);
    let rgb = large_rgb(w, h);
    if gray {
        encode_gray(&rgb, w, h)
    } else {
        encode(&rgb, w, h, sampling, 0)
    }
}

/// The green channel of `rgb` as a grayscale JPEG.
fn encode_gray(rgb: &[u8], w: usize, h: usize) -> Vec<u8> {
    let luma: Vec<u8> = rgb.chunks_exact(3).map(|p| p[1]).collect();
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 90).encode(&luma, w as u16, h as u16, jpeg_encoder::ColorType::Luma).unwrap();
    jpeg
}

#[test]
fn a_frame_without_markers_decodes_in_pieces_exactly_as_in_one() {
    use jpeg_encoder::SamplingFactor::*;
    for (sampling, gray) in [(F_2_1, false), (F_2_2, false), (F_1_1, false), (F_1_1, true)] {
        let jpeg = large(sampling, gray);
        assert!(jpeg.len() > 4 * speculative::MIN_PIECE, "{} bytes: too few to cut", jpeg.len());
        let serial = decode(&jpeg, 1, (0, 0)).unwrap();
        assert_eq!((serial.intervals, serial.pieces), (1, 1));
        for threads in [2, 3, 4] {
            let q = decode(&jpeg, threads, (0, 0)).unwrap();
            assert_eq!(q.pieces, threads, "{sampling:?} gray {gray}: every guess fell into step");
            assert!(q.pixels() == serial.pixels(), "{sampling:?} gray {gray}, {threads} threads");
        }
    }
}

#[test]
fn the_rows_asked_for_decode_as_in_the_whole_frame_and_the_data_below_is_never_read() {
    use jpeg_encoder::SamplingFactor::*;
    let (w, h) = (1200, 900);
    for (sampling, gray, restart) in [(F_2_2, false, 0), (F_2_1, false, 0), (F_1_1, true, 0), (F_2_2, false, 9)] {
        let jpeg = if restart > 0 { encode(&large_rgb(w, h), w, h, sampling, restart) } else { large(sampling, gray) };
        let whole = decode(&jpeg, 1, (0, 0)).unwrap();
        let row_bytes = whole.width() * whole.channels();
        // The scan's last fifth nearly all 1 bits but for its markers and stuffing, which no
        // Huffman table decodes: a decode that reads it fails.
        let scan = parse(&jpeg).unwrap().scan_start;
        let mut damaged = jpeg.clone();
        for at in scan + (jpeg.len() - scan) * 4 / 5..jpeg.len() - 2 {
            if jpeg[at] != 0xFF && jpeg[at - 1] != 0xFF {
                damaged[at] = 0xFE;
            }
        }
        assert!(decode(&damaged, 1, (0, 0)).is_err(), "{sampling:?}: a whole decode reads the damage");
        for threads in [1, 2, 3] {
            for asked in [1, whole.height() / 3, whole.height() / 2, whole.height()] {
                let q = decode_rows(&jpeg, threads, (0, 0), |_, _| asked).unwrap();
                let label = format!("{sampling:?} gray {gray} restart {restart}, {threads} threads, {asked} rows");
                // Whole rows of MCUs (at most 4 rows of the image each).
                let rows = q.rows();
                assert!(rows == whole.height() || (asked..asked + 4).contains(&rows), "{label}: {rows} rows");
                assert!(q.pixels() == whole.pixels()[..q.rows() * row_bytes], "{label}");
                if threads > 1 && restart == 0 && asked > whole.height() / 3 {
                    assert_eq!(q.pieces, threads, "{label}: decoded in pieces");
                }
                if asked <= whole.height() / 2 {
                    let d = decode_rows(&damaged, threads, (0, 0), |_, _| asked).unwrap();
                    assert!(d.pixels() == q.pixels(), "{label}: the damaged tail was read");
                }
            }
        }
    }
}

#[test]
fn the_box_filter_over_the_boxes_window_matches_it_over_the_whole_planes() {
    use crate::sensor::decode::{boxes, crop_resize};
    use jpeg_encoder::SamplingFactor::*;
    // Large enough for the working image's crop.
    let (w, h) = (1900, 1450);
    let rgb = large_rgb(w, h);
    for (sampling, gray) in [(F_2_2, false), (F_2_1, false), (F_1_1, false), (F_1_1, true)] {
        let jpeg = if gray { encode_gray(&rgb, w, h) } else { encode(&rgb, w, h, sampling, 0) };
        let q = decode(&jpeg, 2, (0, 0)).unwrap();
        let (w, h) = (q.width(), q.height());
        let whole = q.planes(0..q.frame.mcus_y, 0..q.frame.mcus_x);
        let (crop_cols, crop_rows) = boxes(w as u32, h as u32).unwrap();
        // The working image's boxes, and boxes at the image's very borders.
        let edges = vec![(0, 1), (1, 5), (w / 2, w / 2 + 3), (w - 3, w)];
        let edge_rows = vec![(0, 2), (h - 1, h)];
        for (cols, rows) in [(&crop_cols, &crop_rows), (&edges, &edge_rows), (&crop_cols, &edge_rows)] {
            let mut windowed = vec![0u8; cols.len() * rows.len() * 3];
            q.box_filter(cols, rows, &mut windowed);
            let mut reference = vec![0u8; windowed.len()];
            box_filter_rows(&whole, cols, rows, &mut reference);
            assert!(windowed == reference, "{sampling:?} gray {gray}: {} boxes", cols.len());
        }
        if gray {
            // Without colour, the box filter is the plain crop and resize of the pixels.
            let mut ours = vec![0u8; 320 * 240 * 3];
            q.box_filter(&crop_cols, &crop_rows, &mut ours);
            let mut plain = vec![0u8; ours.len()];
            crop_resize(&q.pixels(), w as u32, h as u32, 1, &mut plain).unwrap();
            assert!(ours == plain, "gray: the crop and resize of the pixels");
        }
    }
}

#[test]
fn a_damaged_frame_in_pieces_is_an_error_or_an_image_never_a_panic() {
    let jpeg = large(jpeg_encoder::SamplingFactor::F_2_1, false);
    for cut in (jpeg.len() / 3..jpeg.len() - 2).step_by(4999) {
        let e = decode(&jpeg[..cut], 2, (0, 0)).err();
        assert_eq!(e, decode(&jpeg[..cut], 1, (0, 0)).err(), "cut at {cut}: the serial decode's error");
        assert!(e.is_some(), "cut at {cut}");
    }
    let mut rng = 99u64;
    for _ in 0..40 {
        let mut bad = jpeg.clone();
        rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let at = 700 + (rng >> 33) as usize % (bad.len() - 700);
        bad[at] ^= 1 << ((rng >> 20) % 8);
        let (pieces, serial) = (decode(&bad, 2, (0, 0)), decode(&bad, 1, (0, 0)));
        match (pieces, serial) {
            (Ok(p), Ok(s)) => assert!(p.pixels() == s.pixels(), "byte {at}: the same image"),
            (p, s) => assert_eq!(p.err(), s.err(), "byte {at}: the same error"),
        }
    }
}

#[test]
fn grayscale_decodes_to_one_channel() {
    let (w, h) = (64, 48);
    let luma: Vec<u8> = (0..w * h).map(|i| (i % w * 4) as u8).collect();
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 95).encode(&luma, w as u16, h as u16, jpeg_encoder::ColorType::Luma).unwrap();
    let q = decode(&jpeg, 2, (0, 0)).unwrap();
    assert_eq!((q.width(), q.height(), q.channels()), (16, 12, 1));
    let pixels = q.pixels();
    for (x, &p) in pixels.iter().take(16).enumerate() {
        let expected = (x * 16 + 6) as f64; // the mean of 4 columns of x*4
        assert!((p as f64 - expected).abs() <= 2.0, "column {x}: {p}");
    }
}

#[test]
fn damaged_frames_are_errors_never_panics() {
    let (w, h) = (96, 64);
    let jpeg = encode(&picture(w, h), w, h, jpeg_encoder::SamplingFactor::F_2_2, 4);
    assert!(decode(&jpeg, 2, (0, 0)).is_ok());
    // Every truncation, and flipped bytes throughout.
    for cut in 0..jpeg.len() - 2 {
        assert!(decode(&jpeg[..cut], 2, (0, 0)).is_err(), "cut at {cut}");
    }
    let mut rng = 12345u64;
    for _ in 0..2000 {
        let mut bad = jpeg.clone();
        for _ in 0..3 {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let at = (rng >> 33) as usize % bad.len();
            bad[at] ^= 1 << ((rng >> 20) % 8);
        }
        let _ = decode(&bad, 2, (0, 0)); // any answer but a panic
    }
    assert_eq!(decode(b"", 1, (0, 0)).err(), Some(DecodeError::NotJpeg));
}

#[test]
fn progressive_frames_are_left_to_another_decoder() {
    let (w, h) = (64, 48);
    let mut jpeg = Vec::new();
    let mut e = jpeg_encoder::Encoder::new(&mut jpeg, 90);
    e.set_progressive(true);
    e.encode(&picture(w, h), w as u16, h as u16, jpeg_encoder::ColorType::Rgb).unwrap();
    assert_eq!(decode(&jpeg, 1, (0, 0)).err(), Some(DecodeError::Unsupported(Unsupported::Coding(0xC2))));
}
