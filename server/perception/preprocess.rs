//! What the learned detectors see of a frame: its mean colour over non-overlapping square pixel
//! blocks, per channel, scaled to 0–1 and laid out channel-major (CHW), as the training scripts
//! in `models/train/` prepare their inputs. A 320×240 frame in 5×5 blocks is 3×48×64 values.

use crate::sensor::Frame;

/// A frame or buffer that does not fit the block grid.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PreprocessError {
    #[error("a {width}×{height} frame is not a whole number of {block}×{block} blocks")]
    Blocks { width: u32, height: u32, block: usize },
    #[error("a {width}×{height} RGB frame needs {need} bytes; this one holds {got}")]
    FrameBytes { width: u32, height: u32, need: usize, got: usize },
    #[error("3 × {rows} × {cols} block means need room for {need} values; the buffer holds {got}")]
    Output { rows: usize, cols: usize, need: usize, got: usize },
}

/// The block grid of a `width`×`height` image in `block`×`block` blocks: (rows, columns).
pub fn block_grid(width: u32, height: u32, block: usize) -> Result<(usize, usize), PreprocessError> {
    let (w, h) = (width as usize, height as usize);
    if block == 0 || w % block != 0 || h % block != 0 {
        return Err(PreprocessError::Blocks { width, height, block });
    }
    Ok((h / block, w / block))
}

/// Averages `frame` over `block`×`block` pixel blocks into `out`: value (c, y, x) at
/// `c·rows·cols + y·cols + x`, divided by 255. `out` must hold exactly 3·rows·cols values.
pub fn block_mean(frame: &Frame, block: usize, out: &mut [f32]) -> Result<(), PreprocessError> {
    let (rows, cols) = block_grid(frame.width, frame.height, block)?;
    let (w, h) = (frame.width as usize, frame.height as usize);
    if frame.rgb.len() != w * h * 3 {
        return Err(PreprocessError::FrameBytes {
            width: frame.width,
            height: frame.height,
            need: w * h * 3,
            got: frame.rgb.len(),
        });
    }
    let plane = rows * cols;
    if out.len() != 3 * plane {
        return Err(PreprocessError::Output { rows, cols, need: 3 * plane, got: out.len() });
    }
    out.fill(0.0);
    let (red, rest) = out.split_at_mut(plane);
    let (green, blue) = rest.split_at_mut(plane);
    for (y, row) in frame.rgb.chunks_exact(w * 3).enumerate() {
        let first = (y / block) * cols;
        for (x, pixels) in row.chunks_exact(block * 3).enumerate() {
            let mut sum = [0u32; 3];
            for p in pixels.chunks_exact(3) {
                sum[0] += p[0] as u32;
                sum[1] += p[1] as u32;
                sum[2] += p[2] as u32;
            }
            // Sums of at most 255·block² are exact in f32 for any block up to 256 px.
            red[first + x] += sum[0] as f32;
            green[first + x] += sum[1] as f32;
            blue[first + x] += sum[2] as f32;
        }
    }
    let scale = (block * block * 255) as f32;
    out.iter_mut().for_each(|v| *v /= scale);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    /// A `width`×`height` frame whose pixel (x, y) is (x, 2y, 7).
    fn ramp(width: u32, height: u32) -> Frame {
        let rgb = (0..height).flat_map(|y| (0..width).flat_map(move |x| [x as u8, (2 * y) as u8, 7])).collect();
        Frame { seq: 0, captured: Instant::now(), width, height, rgb, truth: None }
    }

    #[test]
    fn block_means_of_a_ramp_are_the_block_centres_channel_major() {
        // 20×10 in 5×5 blocks: 2 rows of 4 blocks. Block (bx, by) spans x 5bx..5bx+4, so its
        // mean red is 5bx + 2, its mean green 2(5by + 2), and blue is 7 everywhere.
        let mut out = vec![f32::NAN; 3 * 2 * 4];
        block_mean(&ramp(20, 10), 5, &mut out).unwrap();
        for by in 0..2 {
            for bx in 0..4 {
                let i = by * 4 + bx;
                let expect = [(5 * bx + 2) as f32, (2 * (5 * by + 2)) as f32, 7.0].map(|v| v / 255.0);
                assert_eq!([out[i], out[8 + i], out[16 + i]], expect, "block ({bx}, {by})");
            }
        }
    }

    #[test]
    fn the_working_frame_is_3_by_48_by_64_in_5_px_blocks() {
        assert_eq!(block_grid(320, 240, 5), Ok((48, 64)));
        let white = Frame { rgb: vec![255; 320 * 240 * 3], ..ramp(320, 240) };
        let mut out = vec![0.0; 3 * 48 * 64];
        block_mean(&white, 5, &mut out).unwrap();
        assert!(out.iter().all(|v| *v == 1.0));
    }

    #[test]
    fn sizes_that_do_not_fit_are_refused_with_the_reason() {
        let e = block_grid(320, 240, 7).unwrap_err();
        assert_eq!(e.to_string(), "a 320×240 frame is not a whole number of 7×7 blocks");
        assert!(block_grid(320, 240, 0).is_err());
        let mut out = vec![0.0; 3 * 48 * 64];
        let short = Frame { rgb: vec![0; 100], ..ramp(320, 240) };
        assert_eq!(
            block_mean(&short, 5, &mut out),
            Err(PreprocessError::FrameBytes { width: 320, height: 240, need: 230_400, got: 100 })
        );
        let mut small = vec![0.0; 10];
        let e = block_mean(&ramp(320, 240), 5, &mut small).unwrap_err();
        assert!(e.to_string().contains("9216") && e.to_string().contains("holds 10"), "{e}");
    }
}
