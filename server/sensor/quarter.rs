//! A baseline JPEG decoder that produces the image at a quarter of its size, for the camera's
//! 8-megapixel MJPEG frames.
//!
//! Each 8×8 block becomes 2×2 pixels, each the exact mean of a 4×4 quadrant of the block as a full
//! decode would give it (before clamping). The mean of a quadrant depends only on the coefficients
//! whose row and column frequencies are 0 or odd, so each such coefficient adds its share to the
//! four outputs (four multiply-adds; the others have zero weights) and the rest are only skipped
//! past. What remains is the entropy decoding of every coefficient, which no decoder can skip: it
//! is the floor. Most of a block's cost there is per coefficient, not per bit, so a code and its
//! value are read by one lookup wherever both fit in [`FAST`] bits.
//!
//! Frames that carry restart markers (DRI) are cut at them and their intervals decoded on several
//! threads at once; a frame without them is cut into pieces decoded at once from guessed starts
//! ([`speculative`]). The planes are made only for the rows of MCUs a caller's boxes reach (the
//! working image crops 15 % off each border). Progressive, arithmetic-coded,
//! 12-bit and multi-scan frames are not handled here ([`QuarterError::Unsupported`]): the caller
//! decodes them another way.

mod speculative;

use std::ops::Range;

const ZIGZAG: [u8; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20, 13, 6, 7, 14, 21,
    28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59, 52, 45, 38, 31, 39, 46, 53, 60, 61, 54,
    47, 55, 62, 63,
];

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum QuarterError {
    /// A valid JPEG this decoder does not handle.
    #[error("{0}")]
    Unsupported(&'static str),
    #[error("corrupt JPEG: {0}")]
    Corrupt(&'static str),
}

use QuarterError::{Corrupt, Unsupported};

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

/// The planes of a window of the MCUs: some of their rows and columns.
struct Planes {
    /// Samples of each plane per row (the planes cover whole MCUs).
    stride: usize,
    /// The image row of the planes' first row.
    first_row: usize,
    /// The image column of the planes' first column.
    first_col: usize,
    planes: Vec<Vec<u8>>,
}

impl Planes {
    /// The row `y` of the image in plane `p`, from the column `first_col` on.
    fn line(&self, p: usize, y: usize) -> &[u8] {
        &self.planes[p][(y - self.first_row) * self.stride..][..self.stride]
    }
}

/// The MCUs (along one axis, `per_mcu` image samples each, `mcus` in all) that the samples
/// `from..to` lie in, with one more on each side, which the chroma's upsampling reads.
fn mcu_window(from: usize, to: usize, per_mcu: usize, mcus: usize) -> Range<usize> {
    (from / per_mcu).saturating_sub(1)..(to.div_ceil(per_mcu) + 1).min(mcus)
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

fn box_filter_rows(planes: &Planes, cols: &[(usize, usize)], rows: &[(usize, usize)], out: &mut [u8]) {
    let n_planes = planes.planes.len();
    let (left, right) = (cols.iter().map(|c| c.0).min().unwrap_or(0), cols.iter().map(|c| c.1).max().unwrap_or(0));
    let (from, to) = (left - planes.first_col, right - planes.first_col);
    // Per plane, the sums down each column of a box's rows (from `left` on), and their running
    // sums across, of which a box's sum is a difference.
    let mut column = vec![0u32; right - left];
    let mut running = vec![vec![0u32; right - left + 1]; n_planes];
    for (j, &(ya, yb)) in rows.iter().enumerate() {
        for (p, running) in running.iter_mut().enumerate() {
            column.fill(0);
            for y in ya..yb {
                for (c, &v) in column.iter_mut().zip(&planes.line(p, y)[from..to]) {
                    *c += v as u32;
                }
            }
            let mut sum = 0;
            for (r, &c) in running[1..].iter_mut().zip(&column) {
                sum += c;
                *r = sum;
            }
        }
        let line = &mut out[j * cols.len() * 3..][..cols.len() * 3];
        for (o, &(xa, xb)) in line.chunks_exact_mut(3).zip(cols) {
            let n = ((yb - ya) * (xb - xa)) as f32;
            let mean = |p: usize| (running[p][xb - left] - running[p][xa - left]) as f32 / n;
            if n_planes == 1 {
                o.fill(clamp(mean(0)));
            } else {
                o.copy_from_slice(&rgb(mean(0), mean(1), mean(2)));
            }
        }
    }
}

/// YCbCr (JFIF) to RGB8.
#[inline]
fn rgb(y: f32, cb: f32, cr: f32) -> [u8; 3] {
    let (cb, cr) = (cb - 128.0, cr - 128.0);
    [clamp(y + 1.402 * cr), clamp(y - 0.344_136 * cb - 0.714_136 * cr), clamp(y + 1.772 * cb)]
}

/// The largest frame decoded here, in pixels.
pub const MAX_PIXELS: usize = 64_000_000;

/// Decodes `jpeg` at a quarter of its size, on up to `threads` threads; a frame whose quarter
/// would be smaller than `at_least` (width, height) is [`QuarterError::Unsupported`].
pub fn decode(jpeg: &[u8], threads: usize, at_least: (usize, usize)) -> Result<Quarter, QuarterError> {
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
) -> Result<Quarter, QuarterError> {
    let frame = parse(jpeg)?;
    let (width, height) = (frame.width.div_ceil(4), frame.height.div_ceil(4));
    if width < at_least.0 || height < at_least.1 {
        return Err(Unsupported("the frame is too small to decode at a quarter of its size"));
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

#[derive(Clone, Copy, Default)]
struct Component {
    id: u8,
    h: usize,
    v: usize,
    quant: usize,
    dc_table: usize,
    ac_table: usize,
    /// This component's first block in an MCU's run of blocks.
    first_block: usize,
}

struct Frame {
    width: usize,
    height: usize,
    components: Vec<Component>,
    h_max: usize,
    v_max: usize,
    mcus_x: usize,
    mcus_y: usize,
    blocks_per_mcu: usize,
    /// MCUs per restart interval (all of them without restart markers).
    restart_interval: usize,
    dc: [Option<Huffman>; 4],
    ac: [Option<Huffman>; 4],
    /// Per component, per zigzag index: the coefficient's weight in each of the 2×2 outputs
    /// (quantiser included); zero where it adds nothing to a quadrant's mean.
    weights: Vec<[[f32; 4]; 64]>,
    /// The component of each block in an MCU, in order.
    plan: Vec<usize>,
    scan_start: usize,
}

impl Frame {
    fn mcus(&self) -> usize {
        self.mcus_x * self.mcus_y
    }

    /// Each component's DC and AC Huffman tables.
    fn tables(&self) -> Result<Vec<(&Huffman, &Huffman)>, QuarterError> {
        self.components
            .iter()
            .map(|c| {
                Ok((
                    self.dc[c.dc_table].as_ref().ok_or(Corrupt("a scan uses a missing Huffman table"))?,
                    self.ac[c.ac_table].as_ref().ok_or(Corrupt("a scan uses a missing Huffman table"))?,
                ))
            })
            .collect()
    }

    /// The quarter-size planes of `mcus_y` rows of MCUs from their 2×2 values, subsampled
    /// chroma upsampled by the triangle filter (¾ of the nearer sample, ¼ of the next, in each
    /// direction, as libjpeg's "fancy" upsampling). The planes are made on separate threads
    /// where `threads` allows.
    fn assemble(&self, coarse: &[u8], mcus_y: usize, mcu_cols: Range<usize>, threads: usize) -> Vec<Vec<u8>> {
        let make = |c: &Component| {
            let own = self.plane(c, coarse, mcus_y, mcu_cols.clone());
            if (c.h, c.v) == (self.h_max, self.v_max) {
                own
            } else {
                upsample(&own, mcu_cols.len() * 2 * c.h, mcus_y * 2 * c.v, c.h < self.h_max, c.v < self.v_max)
            }
        };
        if threads > 1 && self.components.len() == 3 {
            // Luma on one thread, the two chroma planes (smaller, but upsampled) on another.
            std::thread::scope(|scope| {
                let chroma = scope.spawn(|| [make(&self.components[1]), make(&self.components[2])]);
                let luma = make(&self.components[0]);
                let [cb, cr] = chroma.join().expect("a chroma plane's thread panicked");
                vec![luma, cb, cr]
            })
        } else {
            self.components.iter().map(make).collect()
        }
    }

    /// One component's quarter-size samples at its own resolution, out of the values of the
    /// MCUs in the columns `mcu_cols` of the first `mcus_y` rows of `coarse`.
    fn plane(&self, c: &Component, coarse: &[u8], mcus_y: usize, mcu_cols: Range<usize>) -> Vec<u8> {
        let per_mcu = self.blocks_per_mcu * 4;
        let w = mcu_cols.len() * 2 * c.h;
        let mut samples = vec![0u8; w * mcus_y * 2 * c.v];
        let per_row = self.mcus_x * per_mcu;
        for (my, lines) in samples.chunks_exact_mut(2 * c.v * w).enumerate() {
            let mcus = &coarse[my * per_row..][..per_row][mcu_cols.start * per_mcu..mcu_cols.end * per_mcu];
            // Line `i` is row `i % 2` of the blocks in the row `i / 2` of each MCU's.
            for (i, line) in lines.chunks_exact_mut(w).enumerate() {
                let first = (c.first_block + i / 2 * c.h) * 4 + i % 2 * 2;
                // Sampling factors are 1 or 2 ([`parse`] refuses others).
                if c.h == 1 {
                    line_of::<1>(line, mcus, per_mcu, first);
                } else {
                    line_of::<2>(line, mcus, per_mcu, first);
                }
            }
        }
        samples
    }
}

/// One line of a plane whose MCUs hold `H` of its blocks across: from each MCU of `mcus`, the
/// two values at `first` of each of those blocks (4 values apart).
#[inline(always)]
fn line_of<const H: usize>(line: &mut [u8], mcus: &[u8], per_mcu: usize, first: usize) {
    for (out, mcu) in line.chunks_exact_mut(2 * H).zip(mcus.chunks_exact(per_mcu)) {
        for bx in 0..H {
            out[2 * bx..2 * bx + 2].copy_from_slice(&mcu[first + 4 * bx..][..2]);
        }
    }
}

/// Doubles a `w`×`h` plane across and/or down by the triangle filter, in integers as libjpeg
/// does: each direction weighs the nearer sample 3 and the next 1.
fn upsample(src: &[u8], w: usize, h: usize, across: bool, down: bool) -> Vec<u8> {
    let (ow, oh) = (if across { 2 * w } else { w }, if down { 2 * h } else { h });
    let mut out = vec![0u8; ow * oh];
    let mut col = vec![0u16; w];
    let line = |r: usize| &src[r * w..][..w];
    for y in 0..oh {
        // Four times the vertically upsampled row.
        if down {
            let near = y / 2;
            let far = if y % 2 == 0 { near.saturating_sub(1) } else { (near + 1).min(h - 1) };
            for ((c, &a), &b) in col.iter_mut().zip(line(near)).zip(line(far)) {
                *c = 3 * a as u16 + b as u16;
            }
        } else {
            for (c, &a) in col.iter_mut().zip(line(y)) {
                *c = 4 * a as u16;
            }
        }
        let o = &mut out[y * ow..][..ow];
        if across {
            for i in 0..w {
                let (left, right) = (col[i.saturating_sub(1)], col[(i + 1).min(w - 1)]);
                o[2 * i] = ((3 * col[i] + left + 8) >> 4) as u8;
                o[2 * i + 1] = ((3 * col[i] + right + 7) >> 4) as u8;
            }
        } else {
            for (o, &c) in o.iter_mut().zip(&col) {
                *o = ((c + 2) >> 2) as u8;
            }
        }
    }
    out
}

#[inline]
fn clamp(v: f32) -> u8 {
    (v + 0.5).clamp(0.0, 255.0) as u8
}

/// The share of a quadrant's mean that a coefficient of frequency `u` along one axis carries,
/// for the lower (`half` 0) or upper half of that axis: C(u)/2 × the mean of the basis cosine.
fn half_weight(u: usize, half: usize) -> f64 {
    if u == 0 {
        return std::f64::consts::FRAC_1_SQRT_2 / 2.0;
    }
    let mean = (half * 4..half * 4 + 4)
        .map(|x| ((2 * x + 1) as f64 * u as f64 * std::f64::consts::PI / 16.0).cos())
        .sum::<f64>()
        / 4.0;
    mean / 2.0
}

fn weights(quant: &[u16; 64]) -> [[f32; 4]; 64] {
    let mut w = [[0.0; 4]; 64];
    for (k, slot) in w.iter_mut().enumerate() {
        let natural = ZIGZAG[k] as usize;
        let (v, u) = (natural / 8, natural % 8);
        if (u != 0 && u % 2 == 0) || (v != 0 && v % 2 == 0) {
            continue;
        }
        let q = quant[k] as f64;
        for (i, o) in slot.iter_mut().enumerate() {
            let (row_half, col_half) = (i / 2, i % 2);
            *o = (q * half_weight(v, row_half) * half_weight(u, col_half)) as f32;
        }
    }
    w
}

/// A Huffman table: codes up to [`FAST`] bits by one lookup, longer ones by length.
#[derive(Clone)]
struct Huffman {
    /// Indexed by the next FAST bits: (code length, symbol); length 0 when the code is longer.
    fast: Vec<(u8, u8)>,
    /// Indexed by the next FAST bits: a symbol whose code and value bits both fit in them, as
    /// value (i16) << 16 | symbol << 8 | the bits both take; 0 where they do not fit.
    fast_value: Vec<u32>,
    /// Per length 1–16: the largest code of that length (-1: none), and where its symbols start.
    max_code: [i32; 17],
    offset: [i32; 17],
    symbols: Vec<u8>,
}

const FAST: u32 = 10;

impl Huffman {
    /// The table of `counts` codes of each length 1–16 for `symbols`, DC differences' (`dc`) or
    /// AC coefficients'.
    fn new(counts: &[u8; 16], symbols: Vec<u8>, dc: bool) -> Result<Huffman, QuarterError> {
        let mut fast = vec![(0u8, 0u8); 1 << FAST];
        let (mut max_code, mut offset) = ([-1i32; 17], [0i32; 17]);
        let (mut code, mut k) = (0u32, 0usize);
        for len in 1..=16usize {
            let n = counts[len - 1] as usize;
            offset[len] = k as i32 - code as i32;
            for _ in 0..n {
                if code >= 1 << len {
                    return Err(Corrupt("a Huffman table has more codes than fit"));
                }
                if len as u32 <= FAST {
                    let shift = FAST - len as u32;
                    for fill in 0..1u32 << shift {
                        fast[((code << shift) | fill) as usize] = (len as u8, symbols[k]);
                    }
                }
                code += 1;
                k += 1;
            }
            if n > 0 {
                max_code[len] = code as i32 - 1;
            }
            code <<= 1;
        }
        // A symbol's low four bits are the size of the value that follows (DC and AC alike).
        let fast_value = (0..1u32 << FAST)
            .map(|i| {
                let (len, symbol) = (fast[i as usize].0 as u32, fast[i as usize].1 as u32);
                let size = symbol & 15;
                // A DC symbol over 11 is an error, which the slow path reports.
                if len == 0 || len + size > FAST || (dc && symbol > 11) {
                    return 0;
                }
                let v = match size {
                    0 => 0,
                    _ => extend((i >> (FAST - len - size)) as i32 & ((1 << size) - 1), size),
                };
                ((v as i16 as u16 as u32) << 16) | (symbol << 8) | (len + size)
            })
            .collect();
        Ok(Huffman { fast, fast_value, max_code, offset, symbols })
    }
}

/// The `n` (1–16) bits `v` as a signed coefficient value (JPEG's EXTEND).
#[inline(always)]
fn extend(v: i32, n: u32) -> i32 {
    if v < 1 << (n - 1) {
        v - (1 << n) + 1
    } else {
        v
    }
}

/// The entropy-coded bits of one restart interval, stuffed zero bytes removed.
struct Bits<'a> {
    data: &'a [u8],
    pos: usize,
    /// Bytes of the interval (stuffing removed) before `data`, and those read from it since.
    base: u64,
    loaded: u64,
    /// The next bits, most significant first; `count` of them are valid.
    buf: u64,
    count: u32,
    /// Zero bits made up past the end of the data.
    padding: u32,
}

impl<'a> Bits<'a> {
    /// The bits of `data`, which starts `base` bytes (stuffing removed) into its interval.
    fn new(data: &'a [u8], base: u64) -> Bits<'a> {
        Bits { data, pos: 0, base, loaded: 0, buf: 0, count: 0, padding: 0 }
    }

    /// The next bit's place in the interval, stuffing removed (past its end where the padding
    /// has been read).
    fn position(&self) -> u64 {
        (self.base + self.loaded) * 8 + self.padding as u64 - self.count as u64
    }

    fn skip_bit(&mut self) {
        if self.count == 0 {
            self.refill();
        }
        self.consume(1);
    }

    /// Tops the buffer up to at least 57 bits: eight bytes at once where none of them is 0xFF.
    #[inline]
    fn refill(&mut self) {
        if let Some(&next) = self.data.get(self.pos..self.pos + 8).and_then(|b| <&[u8; 8]>::try_from(b).ok()) {
            let x = u64::from_be_bytes(next);
            // Whether a byte of !x is zero (SWAR), that is a byte of x is 0xFF.
            if (!x).wrapping_sub(0x0101_0101_0101_0101) & x & 0x8080_8080_8080_8080 == 0 {
                let take = (64 - self.count) / 8;
                let whole = if take == 8 { x } else { x & !(u64::MAX >> (8 * take)) };
                self.buf |= whole >> self.count;
                self.count += 8 * take;
                self.pos += take as usize;
                self.loaded += take as u64;
                return;
            }
        }
        self.refill_bytes();
    }

    /// [`refill`](Self::refill) a byte at a time, unstuffing and padding past the end.
    #[cold]
    fn refill_bytes(&mut self) {
        while self.count <= 56 {
            let byte = match self.data.get(self.pos) {
                Some(&0xFF) => {
                    // The interval's data ends before its marker; 0xFF 0x00 is a stuffed 0xFF.
                    self.pos += 2;
                    self.loaded += 1;
                    0xFF
                }
                Some(&b) => {
                    self.pos += 1;
                    self.loaded += 1;
                    b
                }
                None => {
                    self.padding += 8;
                    0
                }
            };
            self.buf |= (byte as u64) << (56 - self.count);
            self.count += 8;
        }
    }

    #[inline]
    fn peek(&self, n: u32) -> u32 {
        (self.buf >> (64 - n)) as u32
    }

    #[inline]
    fn consume(&mut self, n: u32) {
        self.buf <<= n;
        self.count -= n;
    }

    #[inline]
    fn symbol(&mut self, table: &Huffman) -> Result<u8, QuarterError> {
        if self.count < 16 {
            self.refill();
        }
        let (len, symbol) = table.fast[self.peek(FAST) as usize];
        if len > 0 {
            self.consume(len as u32);
            return Ok(symbol);
        }
        for len in FAST as usize + 1..=16 {
            let code = self.peek(len as u32) as i32;
            if code <= table.max_code[len] {
                self.consume(len as u32);
                return table
                    .symbols
                    .get((code + table.offset[len]) as usize)
                    .copied()
                    .ok_or(Corrupt("a Huffman code points past its table"));
            }
        }
        Err(Corrupt("a bit sequence that is no Huffman code"))
    }

    /// `n` (≤ 16) bits as a signed coefficient value (JPEG's EXTEND).
    #[inline]
    fn value(&mut self, n: u32) -> i32 {
        if n == 0 {
            return 0;
        }
        if self.count < n {
            self.refill();
        }
        let v = self.peek(n) as i32;
        self.consume(n);
        extend(v, n)
    }

    /// Whether the decoding read past the interval's data (beyond the bits a final partial
    /// byte and the look-ahead may take).
    fn overran(&self) -> bool {
        self.padding > self.count + 8
    }
}

/// Decodes a run of restart intervals into the MCUs from `first_mcu` on, as many as `out` holds.
fn decode_segments(
    frame: &Frame,
    jpeg: &[u8],
    segments: &[(usize, usize)],
    first_mcu: usize,
    out: &mut [u8],
) -> Result<(), QuarterError> {
    let per_mcu = frame.blocks_per_mcu * 4;
    let mut mcu = first_mcu;
    let end_mcu = first_mcu + out.len() / per_mcu;
    let mut chunks = out.chunks_exact_mut(per_mcu);
    let tables = frame.tables()?;
    for &(start, end) in segments {
        let mut bits = Bits::new(&jpeg[start..end], 0);
        let mut predictors = [0i32; 4];
        let last = (mcu + frame.restart_interval).min(end_mcu);
        while mcu < last {
            let chunk = chunks.next().ok_or(Corrupt("more MCUs than the frame holds"))?;
            for (o, &ci) in chunk.chunks_exact_mut(4).zip(&frame.plan) {
                let (dc, ac) = tables[ci];
                let sums = block(&mut bits, dc, ac, &frame.weights[ci], &mut predictors[ci])?;
                o.copy_from_slice(&outputs(predictors[ci], &frame.weights[ci][0], sums));
            }
            mcu += 1;
        }
        if bits.overran() {
            return Err(Corrupt("the entropy-coded data ends too soon"));
        }
    }
    Ok(())
}

/// Decodes one block: returns what its AC coefficients add to each of its 2×2 outputs, and
/// moves `predictor` on to the block's DC value. The DC term is left to [`outputs`], so that a
/// decoder that learns its predictors late ([`speculative`]) gives the very same outputs.
#[inline(always)]
fn block(
    bits: &mut Bits,
    dc: &Huffman,
    ac: &Huffman,
    w: &[[f32; 4]; 64],
    predictor: &mut i32,
) -> Result<[f32; 4], QuarterError> {
    // Enough bits for a code and its value, here and before each coefficient.
    if bits.count < 32 {
        bits.refill();
    }
    let fast = dc.fast_value[bits.peek(FAST) as usize];
    let diff = if fast != 0 {
        bits.consume(fast & 31);
        fast as i32 >> 16
    } else {
        let s = bits.symbol(dc)? as u32;
        if s > 11 {
            return Err(Corrupt("a DC difference longer than 11 bits"));
        }
        bits.value(s)
    };
    *predictor = predictor.wrapping_add(diff);
    let mut acc = [0f32; 4];
    let mut k = 1;
    while k < 64 {
        if bits.count < 32 {
            bits.refill();
        }
        let fast = ac.fast_value[bits.peek(FAST) as usize];
        let (rs, v) = if fast != 0 {
            bits.consume(fast & 31);
            ((fast >> 8) as u8, fast as i32 >> 16)
        } else {
            let rs = bits.symbol(ac)?;
            (rs, bits.value((rs & 15) as u32))
        };
        let run = (rs >> 4) as usize;
        if rs & 15 == 0 {
            if run == 15 {
                k += 16;
                continue;
            }
            break;
        }
        k += run;
        if k > 63 {
            return Err(Corrupt("a coefficient run past the end of a block"));
        }
        // Branchless: a coefficient that adds nothing has zero weights.
        let v = v as f32;
        for (a, x) in acc.iter_mut().zip(w[k]) {
            *a += v * x;
        }
        k += 1;
    }
    Ok(acc)
}

/// A block's 2×2 outputs from its DC value, the DC term's weights (a component's `weights[0]`)
/// and its AC sums, each rounded to the nearest integer (ties to even) and clamped to 0–255.
#[inline(always)]
fn outputs(dc: i32, w0: &[f32; 4], ac: [f32; 4]) -> [u8; 4] {
    let d = dc as f32;
    std::array::from_fn(|i| {
        let v = (d * w0[i] + ac[i] + 128.0).clamp(0.0, 255.0);
        // Adding 2²³ leaves the rounded value in the low bits of the sum's mantissa: one add where
        // a conversion to an integer would take several instructions a lane.
        ((v + 8_388_608.0).to_bits() & 0xFF) as u8
    })
}

/// The scan's restart intervals as byte ranges, checked against the count the frame needs.
fn segments(jpeg: &[u8], start: usize, frame: &Frame) -> Result<Vec<(usize, usize)>, QuarterError> {
    let mut out = Vec::new();
    let (mut begin, mut i) = (start, start);
    loop {
        let Some(at) = memchr::memchr(0xFF, &jpeg[i..]) else {
            return Err(Corrupt("the scan has no end (no EOI marker)"));
        };
        i += at;
        match jpeg.get(i + 1) {
            Some(0x00) => i += 2,
            Some(0xFF) => i += 1,
            Some(0xD0..=0xD7) => {
                out.push((begin, i));
                i += 2;
                begin = i;
            }
            Some(_) => {
                out.push((begin, i));
                break;
            }
            None => return Err(Corrupt("the scan has no end (no EOI marker)")),
        }
    }
    let needed = frame.mcus().div_ceil(frame.restart_interval);
    if out.len() != needed {
        return Err(Corrupt("the scan's restart intervals do not match the frame's size"));
    }
    Ok(out)
}

fn be16(jpeg: &[u8], at: usize) -> Result<usize, QuarterError> {
    match jpeg.get(at..at + 2) {
        Some(b) => Ok(((b[0] as usize) << 8) | b[1] as usize),
        None => Err(Corrupt("the header ends too soon")),
    }
}

/// Reads the markers up to the first scan.
fn parse(jpeg: &[u8]) -> Result<Frame, QuarterError> {
    if jpeg.get(..2) != Some(&[0xFF, 0xD8]) {
        return Err(Corrupt("no start-of-image marker"));
    }
    let mut quant = [[0u16; 64]; 4];
    let mut dc: [Option<Huffman>; 4] = Default::default();
    let mut ac: [Option<Huffman>; 4] = Default::default();
    let mut frame_info: Option<(usize, usize, Vec<Component>)> = None;
    let mut restart_interval = 0;
    let mut i = 2;
    loop {
        // Fill bytes may precede a marker.
        while jpeg.get(i) == Some(&0xFF) && jpeg.get(i + 1) == Some(&0xFF) {
            i += 1;
        }
        if jpeg.get(i) != Some(&0xFF) {
            return Err(Corrupt("a marker was expected"));
        }
        let marker = *jpeg.get(i + 1).ok_or(Corrupt("the header ends too soon"))?;
        let len = be16(jpeg, i + 2)?;
        let body = jpeg.get(i + 4..i + 2 + len).ok_or(Corrupt("a marker segment runs past the end"))?;
        if len < 2 {
            return Err(Corrupt("a marker segment shorter than its length field"));
        }
        match marker {
            0xC0 | 0xC1 => {
                if body.first() != Some(&8) {
                    return Err(Unsupported("only 8-bit samples are decoded at quarter size"));
                }
                let height = be16(body, 1)?;
                let width = be16(body, 3)?;
                let n = *body.get(5).ok_or(Corrupt("a short frame header"))? as usize;
                if width == 0 || height == 0 {
                    return Err(Unsupported("the frame's height is given later (DNL)"));
                }
                if width * height > MAX_PIXELS {
                    return Err(Unsupported("frames over 64 megapixels"));
                }
                if n != 1 && n != 3 {
                    return Err(Unsupported("only grayscale and 3-component frames are decoded at quarter size"));
                }
                let mut components = Vec::new();
                for k in 0..n {
                    let c = body.get(6 + 3 * k..9 + 3 * k).ok_or(Corrupt("a short frame header"))?;
                    let (h, v) = ((c[1] >> 4) as usize, (c[1] & 15) as usize);
                    if !(1..=2).contains(&h) || !(1..=2).contains(&v) || c[2] > 3 {
                        return Err(Unsupported("sampling factors other than 1 and 2"));
                    }
                    components.push(Component { id: c[0], h, v, quant: c[2] as usize, ..Default::default() });
                }
                if n == 1 {
                    // A single-component scan is not interleaved: one block per MCU.
                    (components[0].h, components[0].v) = (1, 1);
                }
                frame_info = Some((width, height, components));
            }
            0xC2 | 0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => {
                return Err(Unsupported("progressive, lossless and arithmetic-coded JPEG"));
            }
            0xC4 => {
                let mut p = 0;
                while p < body.len() {
                    let class_id = body[p];
                    let counts: [u8; 16] =
                        body.get(p + 1..p + 17).ok_or(Corrupt("a short Huffman table"))?.try_into().unwrap();
                    let total: usize = counts.iter().map(|&c| c as usize).sum();
                    let symbols = body.get(p + 17..p + 17 + total).ok_or(Corrupt("a short Huffman table"))?.to_vec();
                    let (class, id) = ((class_id >> 4) as usize, (class_id & 15) as usize);
                    if id > 3 || class > 1 {
                        return Err(Corrupt("a Huffman table with a bad class or id"));
                    }
                    let table = Some(Huffman::new(&counts, symbols, class == 0)?);
                    if class == 0 {
                        dc[id] = table;
                    } else {
                        ac[id] = table;
                    }
                    p += 17 + total;
                }
            }
            0xDB => {
                let mut p = 0;
                while p < body.len() {
                    let (precision, id) = ((body[p] >> 4) as usize, (body[p] & 15) as usize);
                    if id > 3 {
                        return Err(Corrupt("a quantisation table with a bad id"));
                    }
                    let size = if precision == 0 { 64 } else { 128 };
                    let t = body.get(p + 1..p + 1 + size).ok_or(Corrupt("a short quantisation table"))?;
                    for k in 0..64 {
                        quant[id][k] =
                            if precision == 0 { t[k] as u16 } else { ((t[2 * k] as u16) << 8) | t[2 * k + 1] as u16 };
                    }
                    p += 1 + size;
                }
            }
            0xDD => restart_interval = be16(body, 0)?,
            0xDA => {
                let (width, height, mut components) = frame_info.ok_or(Corrupt("a scan before the frame header"))?;
                let n = *body.first().ok_or(Corrupt("a short scan header"))? as usize;
                if n != components.len() {
                    return Err(Unsupported("frames whose components come in several scans"));
                }
                for k in 0..n {
                    let s = body.get(1 + 2 * k..3 + 2 * k).ok_or(Corrupt("a short scan header"))?;
                    let c = components
                        .iter_mut()
                        .find(|c| c.id == s[0])
                        .ok_or(Corrupt("a scan names an unknown component"))?;
                    (c.dc_table, c.ac_table) = ((s[1] >> 4) as usize, (s[1] & 15) as usize);
                    if c.dc_table > 3 || c.ac_table > 3 {
                        return Err(Corrupt("a scan names a bad Huffman table"));
                    }
                }
                let (h_max, v_max) = (
                    components.iter().map(|c| c.h).max().unwrap_or(1),
                    components.iter().map(|c| c.v).max().unwrap_or(1),
                );
                let mut first_block = 0;
                for c in &mut components {
                    c.first_block = first_block;
                    first_block += c.h * c.v;
                }
                let (mcus_x, mcus_y) = (width.div_ceil(8 * h_max), height.div_ceil(8 * v_max));
                let mcus = mcus_x * mcus_y;
                let weights: Vec<_> = components.iter().map(|c| weights(&quant[c.quant])).collect();
                let plan =
                    components.iter().enumerate().flat_map(|(ci, c)| std::iter::repeat_n(ci, c.h * c.v)).collect();
                return Ok(Frame {
                    width,
                    height,
                    h_max,
                    v_max,
                    mcus_x,
                    mcus_y,
                    blocks_per_mcu: first_block,
                    restart_interval: if restart_interval == 0 { mcus } else { restart_interval },
                    components,
                    dc,
                    ac,
                    weights,
                    plan,
                    scan_start: i + 2 + len,
                });
            }
            0xD8 | 0xD9 | 0xD0..=0xD7 | 0x01 => return Err(Corrupt("a marker out of place before the scan")),
            _ => {} // APPn, COM and the rest: skipped
        }
        i += 2 + len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test image: smooth gradients, a sharp edge and fine texture.
    fn picture(w: usize, h: usize) -> Vec<u8> {
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) * 3;
                let edge = if x > w / 3 { 200 } else { 60 };
                let texture = ((x * 7 + y * 13) % 17) as u8 * 3;
                rgb[i] = (x * 255 / w) as u8;
                rgb[i + 1] = edge - texture;
                rgb[i + 2] = (y * 255 / h) as u8 ^ texture;
            }
        }
        rgb
    }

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
                    assert_eq!(
                        (fast & 31, (fast >> 8) as u8, fast as i32 >> 16),
                        (taken, symbol, value),
                        "entry {i:#x}"
                    );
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
        for sampling in [
            jpeg_encoder::SamplingFactor::F_1_1,
            jpeg_encoder::SamplingFactor::F_2_1,
            jpeg_encoder::SamplingFactor::F_2_2,
        ] {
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
        jpeg_encoder::Encoder::new(&mut jpeg, 90)
            .encode(&luma, w as u16, h as u16, jpeg_encoder::ColorType::Luma)
            .unwrap();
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
            let jpeg =
                if restart > 0 { encode(&large_rgb(w, h), w, h, sampling, restart) } else { large(sampling, gray) };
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
        jpeg_encoder::Encoder::new(&mut jpeg, 95)
            .encode(&luma, w as u16, h as u16, jpeg_encoder::ColorType::Luma)
            .unwrap();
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
        assert_eq!(decode(b"", 1, (0, 0)).err(), Some(Corrupt("no start-of-image marker")));
    }

    #[test]
    fn progressive_frames_are_left_to_another_decoder() {
        let (w, h) = (64, 48);
        let mut jpeg = Vec::new();
        let mut e = jpeg_encoder::Encoder::new(&mut jpeg, 90);
        e.set_progressive(true);
        e.encode(&picture(w, h), w as u16, h as u16, jpeg_encoder::ColorType::Rgb).unwrap();
        assert!(matches!(decode(&jpeg, 1, (0, 0)), Err(Unsupported(_))));
    }
}
