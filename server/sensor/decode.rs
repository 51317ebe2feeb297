//! GelSight Mini frames to the working image: the camera's MJPEG 3280×2464 frame is decoded at a
//! quarter of its size (820×616, each pixel the mean of a 4×4 square of the full image; see
//! [`super::jpeg`]) instead of a full 8-megapixel decode, then the official preprocessing applies:
//! 15 % cropped off each border (the rows below the crop are not decoded at all) and a box-filter
//! resize to 320×240.
//!
//! Decoding is the dominant CPU cost of the sensor path (`cargo bench --bench decode`).

use super::jpeg;
use super::{FRAME_HEIGHT, FRAME_WIDTH};

/// Share of each border the official GelSight preprocessing crops away.
pub const CROP: f64 = 0.15;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("not a decodable JPEG frame: {0}")]
    Jpeg(#[from] jpeg::DecodeError),
    /// A frame left to `jpeg-decoder` (progressive, 12-bit, …) that it refused too, in its words.
    #[error("not a decodable JPEG frame: {0}")]
    Fallback(String),
    #[error("unsupported JPEG pixel format {0:?} (expected RGB or grayscale)")]
    PixelFormat(jpeg_decoder::PixelFormat),
    #[error("the frame is {0}×{1}, too small for a {FRAME_WIDTH}×{FRAME_HEIGHT} working image after cropping")]
    TooSmall(u32, u32),
}

/// Threads a frame's restart intervals are decoded on: the machine's cores, at most 4.
pub fn decode_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).min(4)
}

/// Decodes one MJPEG frame into `out` (RGB8, 320×240), its restart intervals (if it has them)
/// on [`decode_threads`] threads.
pub fn decode_frame(jpeg: &[u8], out: &mut [u8]) -> Result<(), DecodeError> {
    decode_frame_on(jpeg, out, decode_threads())
}

/// The size, before cropping, that still covers 320×240 once [`CROP`] is cut off each border.
fn wanted() -> (usize, usize) {
    let keep = 1.0 - 2.0 * CROP;
    ((FRAME_WIDTH as f64 / keep).ceil() as usize, (FRAME_HEIGHT as f64 / keep).ceil() as usize)
}

/// As [`decode_frame`], on up to `threads` threads. Frames large enough are decoded at a
/// quarter of their size by [`super::jpeg`]; the rest (small, progressive, …) by
/// `jpeg-decoder` at the smallest scale that covers the working image.
pub fn decode_frame_on(jpeg: &[u8], out: &mut [u8], threads: usize) -> Result<(), DecodeError> {
    assert_eq!(out.len(), (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize, "output must be 320×240 RGB");
    // The rows below the crop are never decoded.
    let bottom = |w: usize, h: usize| boxes(w as u32, h as u32).map_or(h, |(_, rows)| rows.last().map_or(h, |r| r.1));
    match jpeg::decode_rows(jpeg, threads, wanted(), bottom) {
        Ok(q) => {
            let (cols, rows) = boxes(q.width() as u32, q.height() as u32)?;
            q.box_filter(&cols, &rows, out);
            Ok(())
        }
        Err(jpeg::DecodeError::Unsupported(_)) => decode_scaled(jpeg, out),
        Err(e) => Err(e.into()),
    }
}

/// The `jpeg-decoder` path: its DCT scaling (1/8, 1/4, 1/2) at the smallest scale that covers
/// the working image.
pub fn decode_scaled(jpeg: &[u8], out: &mut [u8]) -> Result<(), DecodeError> {
    let mut decoder = jpeg_decoder::Decoder::new(jpeg);
    decoder.read_info().map_err(|e| DecodeError::Fallback(e.to_string()))?;
    let (want_w, want_h) = wanted();
    let (w, h) = decoder.scale(want_w as u16, want_h as u16).map_err(|e| DecodeError::Fallback(e.to_string()))?;
    let pixels = decoder.decode().map_err(|e| DecodeError::Fallback(e.to_string()))?;
    let format = decoder.info().map(|i| i.pixel_format).ok_or_else(|| DecodeError::Fallback("no image info".into()))?;
    let channels = match format {
        jpeg_decoder::PixelFormat::RGB24 => 3,
        jpeg_decoder::PixelFormat::L8 => 1,
        other => return Err(DecodeError::PixelFormat(other)),
    };
    crop_resize(&pixels, w as u32, h as u32, channels, out)
}

/// Source index ranges, one per output column or row.
pub type Spans = Vec<(usize, usize)>;

/// The source columns and rows each output column and row of the 320×240 working image averages,
/// once [`CROP`] is cut off each border of a `w`×`h` image.
pub fn boxes(w: u32, h: u32) -> Result<(Spans, Spans), DecodeError> {
    let (x0, y0) = ((w as f64 * CROP).round(), (h as f64 * CROP).round());
    let (cw, ch) = (w as f64 - 2.0 * x0, h as f64 - 2.0 * y0);
    if cw < FRAME_WIDTH as f64 || ch < FRAME_HEIGHT as f64 {
        return Err(DecodeError::TooSmall(w, h));
    }
    // Source rows (columns) whose centres fall in each output row (column).
    let spans = |start: f64, step: f64, n: u32| -> Vec<(usize, usize)> {
        (0..n as usize)
            .map(|o| {
                let a = (start + o as f64 * step).round() as usize;
                (a, ((start + (o + 1) as f64 * step).round() as usize).max(a + 1))
            })
            .collect()
    };
    Ok((spans(x0, cw / FRAME_WIDTH as f64, FRAME_WIDTH), spans(y0, ch / FRAME_HEIGHT as f64, FRAME_HEIGHT)))
}

/// Crops [`CROP`] off each border of an image and box-filters the rest to 320×240 RGB.
pub fn crop_resize(src: &[u8], w: u32, h: u32, channels: usize, out: &mut [u8]) -> Result<(), DecodeError> {
    let (cols, rows) = boxes(w, h)?;
    let stride = w as usize * channels;
    for (oy, &(ya, yb)) in rows.iter().enumerate() {
        for (ox, &(xa, xb)) in cols.iter().enumerate() {
            let mut sum = [0u32; 3];
            for y in ya..yb {
                let row = &src[y * stride..];
                for x in xa..xb {
                    let p = &row[x * channels..];
                    for (k, s) in sum.iter_mut().enumerate() {
                        *s += p[if channels == 3 { k } else { 0 }] as u32;
                    }
                }
            }
            let n = ((yb - ya) * (xb - xa)) as u32;
            let o = (oy * FRAME_WIDTH as usize + ox) * 3;
            for k in 0..3 {
                out[o + k] = ((sum[k] + n / 2) / n) as u8;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let mut out = vec![0u8; 320 * 240 * 3];
        assert_eq!(decode_frame(b"not a jpeg", &mut out), Err(DecodeError::Jpeg(jpeg::DecodeError::NotJpeg)));
        assert_eq!(decode_frame(&[], &mut out), Err(DecodeError::Jpeg(jpeg::DecodeError::NotJpeg)));
    }

    #[test]
    fn a_small_frame_is_refused() {
        let mut out = vec![0u8; 320 * 240 * 3];
        let e = crop_resize(&[0; 100 * 100 * 3], 100, 100, 3, &mut out).unwrap_err();
        assert!(e.to_string().contains("too small"), "{e}");
    }

    #[test]
    fn crop_takes_the_centre() {
        // A 400×300 image whose 15 % border is black and whose centre is white.
        let (w, h) = (480u32, 360u32);
        let mut src = vec![0u8; (w * h * 3) as usize];
        for y in 54..306 {
            for x in 72..408 {
                let i = ((y * w + x) * 3) as usize;
                src[i..i + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
        let mut out = vec![0u8; 320 * 240 * 3];
        crop_resize(&src, w, h, 3, &mut out).unwrap();
        assert!(out.iter().all(|&v| v == 255), "only the white centre remains");
    }
}
