//! The quarter-size planes out of the blocks' 2×2 values: chroma upsampling, colour
//! conversion and the box filter.

use super::header::{Component, Frame};
use std::ops::Range;

/// The planes of a window of the MCUs: some of their rows and columns.
pub(super) struct Planes {
    /// Samples of each plane per row (the planes cover whole MCUs).
    pub(super) stride: usize,
    /// The image row of the planes' first row.
    pub(super) first_row: usize,
    /// The image column of the planes' first column.
    pub(super) first_col: usize,
    pub(super) planes: Vec<Vec<u8>>,
}

impl Planes {
    /// The row `y` of the image in plane `p`, from the column `first_col` on.
    pub(super) fn line(&self, p: usize, y: usize) -> &[u8] {
        &self.planes[p][(y - self.first_row) * self.stride..][..self.stride]
    }
}

/// The MCUs (along one axis, `per_mcu` image samples each, `mcus` in all) that the samples
/// `from..to` lie in, with one more on each side, which the chroma's upsampling reads.
pub(super) fn mcu_window(from: usize, to: usize, per_mcu: usize, mcus: usize) -> Range<usize> {
    (from / per_mcu).saturating_sub(1)..(to.div_ceil(per_mcu) + 1).min(mcus)
}

pub(super) fn box_filter_rows(planes: &Planes, cols: &[(usize, usize)], rows: &[(usize, usize)], out: &mut [u8]) {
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
pub(super) fn rgb(y: f32, cb: f32, cr: f32) -> [u8; 3] {
    let (cb, cr) = (cb - 128.0, cr - 128.0);
    [clamp(y + 1.402 * cr), clamp(y - 0.344_136 * cb - 0.714_136 * cr), clamp(y + 1.772 * cb)]
}

impl Frame {
    /// The quarter-size planes of `mcus_y` rows of MCUs from their 2×2 values, subsampled
    /// chroma upsampled by the triangle filter (¾ of the nearer sample, ¼ of the next, in each
    /// direction, as libjpeg's "fancy" upsampling). The planes are made on separate threads
    /// where `threads` allows.
    pub(super) fn assemble(
        &self,
        coarse: &[u8],
        mcus_y: usize,
        mcu_cols: Range<usize>,
        threads: usize,
    ) -> Vec<Vec<u8>> {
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
    pub(super) fn plane(&self, c: &Component, coarse: &[u8], mcus_y: usize, mcu_cols: Range<usize>) -> Vec<u8> {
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
pub(super) fn line_of<const H: usize>(line: &mut [u8], mcus: &[u8], per_mcu: usize, first: usize) {
    for (out, mcu) in line.chunks_exact_mut(2 * H).zip(mcus.chunks_exact(per_mcu)) {
        for bx in 0..H {
            out[2 * bx..2 * bx + 2].copy_from_slice(&mcu[first + 4 * bx..][..2]);
        }
    }
}

/// Doubles a `w`×`h` plane across and/or down by the triangle filter, in integers as libjpeg
/// does: each direction weighs the nearer sample 3 and the next 1.
pub(super) fn upsample(src: &[u8], w: usize, h: usize, across: bool, down: bool) -> Vec<u8> {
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
pub(super) fn clamp(v: f32) -> u8 {
    (v + 0.5).clamp(0.0, 255.0) as u8
}
