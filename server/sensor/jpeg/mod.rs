//! A baseline JPEG decoder that produces the image at a quarter of its size, for the camera's
//! 8-megapixel MJPEG frames.
//!
//! Each 8×8 block becomes 2×2 pixels, each the exact mean of a 4×4 quadrant of the block as a full
//! decode would give it (before clamping). The mean of a quadrant depends only on the coefficients
//! whose row and column frequencies are 0 or odd, so each such coefficient adds its share to the
//! four outputs (four multiply-adds; the others have zero weights) and the rest are only skipped
//! past. What remains is the entropy decoding of every coefficient, which no decoder can skip: it
//! is the floor. Most of a block's cost there is per coefficient, not per bit, so a code and its
//! value are read by one lookup wherever both fit in 10 bits.
//!
//! Frames that carry restart markers (DRI) are cut at them and their intervals decoded on several
//! threads at once; a frame without them is cut into pieces decoded at once from guessed starts
//! (`speculative.rs`). The planes are made only for the rows of MCUs a caller's boxes reach (the
//! working image crops 15 % off each border). Progressive, arithmetic-coded,
//! 12-bit and multi-scan frames are not handled here ([`Unsupported`]): the caller
//! decodes them another way.
//!
//! The API is small: [`decode_rows`] (or [`decode`]) takes the bytes, the threads and how far
//! down the caller needs the image, and gives a [`Quarter`] (its planes as pixels, or
//! box-filtered into a smaller image) or a [`DecodeError`] that says, as data, what is wrong.
//! Inside, `header.rs` reads the markers, `entropy.rs` the coefficients, `planes.rs` makes the
//! planes, and `speculative.rs` decodes a frame without restart markers in parallel pieces.

mod entropy;
mod header;
mod planes;
mod speculative;
#[cfg(test)]
mod tests;

use entropy::decode_segments;
use header::{parse, segments, Frame};
use planes::{box_filter_rows, mcu_window, rgb, Planes};
use std::ops::Range;

/// Why a frame gave no image, as data: the bytes are no JPEG, end too soon, contradict
/// themselves, or are a valid JPEG of a kind this decoder leaves to another.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("not a JPEG (no start-of-image marker)")]
    NotJpeg,
    /// The bytes stop before the image does: a frame cut short on its way from the camera.
    #[error("the JPEG is cut short: {0}")]
    Truncated(&'static str),
    #[error("corrupt JPEG: {0}")]
    Corrupt(&'static str),
    /// A valid JPEG this decoder does not handle.
    #[error("{0}")]
    Unsupported(#[from] Unsupported),
}

/// The valid JPEGs this decoder refuses, each for another decoder to handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Unsupported {
    /// Start-of-frame marker 0xFFC1..=0xFFCF other than baseline's 0xFFC0.
    #[error("progressive, lossless and arithmetic-coded JPEG (SOF marker 0xFF{0:02X}) is not decoded at quarter size")]
    Coding(u8),
    #[error("only 8-bit samples are decoded at quarter size, not {0}-bit")]
    Precision(u8),
    #[error("the frame's height is given later (DNL)")]
    HeightLater,
    #[error("frames over 64 megapixels are not decoded")]
    TooLarge,
    #[error("only grayscale and 3-component frames are decoded at quarter size, not {0} components")]
    Components(u8),
    #[error("sampling factors other than 1 and 2")]
    Sampling,
    #[error("frames whose components come in several scans")]
    MultiScan,
    #[error("the frame is {0}×{1}, too small to decode at a quarter of its size")]
    TooSmall(usize, usize),
}

use DecodeError::Corrupt;

/// An image at a quarter of the frame's width and height (rounded up), as its MCUs' 2×2 values:
/// its Y (or gray) plane and, for colour frames, its Cb and Cr planes upsampled to the same size
/// are made for the rows asked for.
pub struct Quarter {
    frame: Frame,
    /// Each MCU's blocks' 2×2 values, MCU after MCU.
    coarse: Vec<u8>,
    /// The rows of MCUs decoded, from the top.
    mcu_rows: usize,
    /// The intervals between restart markers, decoded in parallel where more than one.
    pub intervals: usize,
    /// The pieces a lone interval was decoded in, in parallel where more than one.
    pub pieces: usize,
    /// Threads the planes and [`box_filter`](Self::box_filter) may be shared out between.
    threads: usize,
}

impl Quarter {
    /// The image's width: a quarter of the frame's, rounded up.
    pub fn width(&self) -> usize {
        self.frame.width.div_ceil(4)
    }

    /// The image's height: a quarter of the frame's, rounded up.
    pub fn height(&self) -> usize {
        self.frame.height.div_ceil(4)
    }

    /// The image's rows that were decoded whole, from the top: all of them, or all but the
    /// last row of MCUs decoded (which only the chroma's upsampling reads).
    pub fn rows(&self) -> usize {
        if self.mcu_rows == self.frame.mcus_y {
            self.height()
        } else {
            (self.mcu_rows - 1) * 2 * self.frame.v_max
        }
    }

    /// 3 for colour, 1 for grayscale.
    pub fn channels(&self) -> usize {
        if self.frame.components.len() == 1 {
            1
        } else {
            3
        }
    }

    /// The planes of the MCUs in the rows `mcu_rows` and the columns `mcu_cols`.
    fn planes(&self, mcu_rows: Range<usize>, mcu_cols: Range<usize>) -> Planes {
        let f = &self.frame;
        let per_row = f.mcus_x * f.blocks_per_mcu * 4;
        let coarse = &self.coarse[mcu_rows.start * per_row..mcu_rows.end * per_row];
        Planes {
            stride: mcu_cols.len() * 2 * f.h_max,
            first_row: mcu_rows.start * 2 * f.v_max,
            first_col: mcu_cols.start * 2 * f.h_max,
            planes: f.assemble(coarse, mcu_rows.len(), mcu_cols, self.threads),
        }
    }

    /// The image's [`rows`](Self::rows) as RGB8 (or gray), row-major.
    pub fn pixels(&self) -> Vec<u8> {
        let c = self.channels();
        let planes = self.planes(0..self.mcu_rows, 0..self.frame.mcus_x);
        let (width, height) = (self.width(), self.rows());
        let mut out = vec![0u8; width * height * c];
        for y in 0..height {
            for x in 0..width {
                let o = &mut out[(y * width + x) * c..][..c];
                let at = |p: usize| planes.line(p, y)[x];
                match c {
                    1 => o[0] = at(0),
                    _ => o.copy_from_slice(&rgb(at(0) as f32, at(1) as f32, at(2) as f32)),
                }
            }
        }
        out
    }

    /// Box-filters the image into `out` (RGB8): output column `i` averages the columns
    /// `cols[i].0..cols[i].1`, row `j` the rows `rows[j].0..rows[j].1`; colour is converted after
    /// the averaging (it is affine, so only clamping could tell the order apart). Only the MCUs
    /// the boxes reach are made into planes (with one more on each side, which the chroma's
    /// upsampling reads).
    pub fn box_filter(&self, cols: &[(usize, usize)], rows: &[(usize, usize)], out: &mut [u8]) {
        assert_eq!(out.len(), cols.len() * rows.len() * 3);
        assert!(
            cols.iter().all(|c| c.0 < c.1 && c.1 <= self.width())
                && rows.iter().all(|r| r.0 < r.1 && r.1 <= self.rows())
        );
        let span =
            |b: &[(usize, usize)]| (b.iter().map(|r| r.0).min().unwrap_or(0), b.iter().map(|r| r.1).max().unwrap_or(0));
        let ((top, bottom), (left, right)) = (span(rows), span(cols));
        let f = &self.frame;
        let planes = &self.planes(
            mcu_window(top, bottom, 2 * f.v_max, self.mcu_rows),
            mcu_window(left, right, 2 * f.h_max, f.mcus_x),
        );
        let per_thread = rows.len().div_ceil(self.threads.max(1)).max(1);
        if per_thread == rows.len() {
            return box_filter_rows(planes, cols, rows, out);
        }
        // All shares but the first on threads of their own, the first on this one.
        let mut shares = rows.chunks(per_thread).zip(out.chunks_mut(per_thread * cols.len() * 3));
        let (first_rows, first_out) = shares.next().expect("at least two shares");
        std::thread::scope(|scope| {
            for (rows, out) in shares {
                scope.spawn(move || box_filter_rows(planes, cols, rows, out));
            }
            box_filter_rows(planes, cols, first_rows, first_out);
        });
    }
}

/// The largest frame decoded here, in pixels.
pub const MAX_PIXELS: usize = 64_000_000;

/// Decodes `jpeg` at a quarter of its size, on up to `threads` threads; a frame whose quarter
/// would be smaller than `at_least` (width, height) is [`DecodeError::Unsupported`].
pub fn decode(jpeg: &[u8], threads: usize, at_least: (usize, usize)) -> Result<Quarter, DecodeError> {
    decode_rows(jpeg, threads, at_least, |_, height| height)
}

/// As [`decode`], but only as far down as the image's first `rows(width, height)` rows (of its
/// quarter size) need: the rows of MCUs they reach and one more, which the chroma's upsampling
/// reads. The entropy-coded data after those is never read; [`Quarter::rows`] says how many
/// rows came out whole.
pub fn decode_rows(
    jpeg: &[u8],
    threads: usize,
    at_least: (usize, usize),
    rows: impl FnOnce(usize, usize) -> usize,
) -> Result<Quarter, DecodeError> {
    let frame = parse(jpeg)?;
    let (width, height) = (frame.width.div_ceil(4), frame.height.div_ceil(4));
    if width < at_least.0 || height < at_least.1 {
        return Err(Unsupported::TooSmall(frame.width, frame.height).into());
    }
    let mcu_rows = mcu_window(0, rows(width, height).min(height), 2 * frame.v_max, frame.mcus_y).end;
    let mcus = mcu_rows * frame.mcus_x;
    let segments = segments(jpeg, frame.scan_start, &frame)?;
    // The intervals that reach those MCUs.
    let segments = &segments[..mcus.div_ceil(frame.restart_interval)];
    let per_mcu = frame.blocks_per_mcu * 4;
    let mut coarse = vec![0u8; mcus * per_mcu];
    let threads = threads.max(1);
    let runs = threads.min(segments.len());
    let mut pieces = 1;
    if segments.len() == 1 && speculative::worth_splitting(speculative::reach(&frame, segments[0], mcus), threads) {
        let (start, end) = segments[0];
        pieces = speculative::decode(&frame, &jpeg[start..end], threads, &mut coarse)?;
    } else if runs == 1 {
        decode_segments(&frame, jpeg, segments, 0, &mut coarse)?;
    } else {
        // Contiguous runs of intervals, one per thread, each writing its own MCUs.
        let per_thread = segments.len().div_ceil(runs);
        std::thread::scope(|scope| {
            let mut rest = coarse.as_mut_slice();
            let mut handles = Vec::new();
            for (i, run) in segments.chunks(per_thread).enumerate() {
                let first_mcu = i * per_thread * frame.restart_interval;
                let mcus = (run.len() * frame.restart_interval).min(mcus - first_mcu);
                let (mine, others) = std::mem::take(&mut rest).split_at_mut(mcus * per_mcu);
                rest = others;
                let frame = &frame;
                handles.push(scope.spawn(move || decode_segments(frame, jpeg, run, first_mcu, mine)));
            }
            handles.into_iter().try_for_each(|h| h.join().unwrap_or(Err(Corrupt("a decoder thread panicked"))))
        })?;
    }
    Ok(Quarter { frame, coarse, mcu_rows, intervals: segments.len(), pieces, threads })
}
