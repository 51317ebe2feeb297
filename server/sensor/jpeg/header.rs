//! The markers up to the first scan, and the scan's restart intervals.

use super::entropy::Huffman;
use super::DecodeError::{self, Corrupt, NotJpeg, Truncated};
use super::{Unsupported, MAX_PIXELS};

pub(super) const ZIGZAG: [u8; 64] = [
    0, 1, 8, 16, 9, 2, 3, 10, 17, 24, 32, 25, 18, 11, 4, 5, 12, 19, 26, 33, 40, 48, 41, 34, 27, 20, 13, 6, 7, 14, 21,
    28, 35, 42, 49, 56, 57, 50, 43, 36, 29, 22, 15, 23, 30, 37, 44, 51, 58, 59, 52, 45, 38, 31, 39, 46, 53, 60, 61, 54,
    47, 55, 62, 63,
];

#[derive(Clone, Copy, Default)]
pub(super) struct Component {
    pub(super) id: u8,
    pub(super) h: usize,
    pub(super) v: usize,
    pub(super) quant: usize,
    pub(super) dc_table: usize,
    pub(super) ac_table: usize,
    /// This component's first block in an MCU's run of blocks.
    pub(super) first_block: usize,
}

pub(super) struct Frame {
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) components: Vec<Component>,
    pub(super) h_max: usize,
    pub(super) v_max: usize,
    pub(super) mcus_x: usize,
    pub(super) mcus_y: usize,
    pub(super) blocks_per_mcu: usize,
    /// MCUs per restart interval (all of them without restart markers).
    pub(super) restart_interval: usize,
    pub(super) dc: [Option<Huffman>; 4],
    pub(super) ac: [Option<Huffman>; 4],
    /// Per component, per zigzag index: the coefficient's weight in each of the 2×2 outputs
    /// (quantiser included); zero where it adds nothing to a quadrant's mean.
    pub(super) weights: Vec<[[f32; 4]; 64]>,
    /// The component of each block in an MCU, in order.
    pub(super) plan: Vec<usize>,
    pub(super) scan_start: usize,
}

impl Frame {
    pub(super) fn mcus(&self) -> usize {
        self.mcus_x * self.mcus_y
    }

    /// Each component's DC and AC Huffman tables.
    pub(super) fn tables(&self) -> Result<Vec<(&Huffman, &Huffman)>, DecodeError> {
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
}

/// The share of a quadrant's mean that a coefficient of frequency `u` along one axis carries,
/// for the lower (`half` 0) or upper half of that axis: C(u)/2 × the mean of the basis cosine.
pub(super) fn half_weight(u: usize, half: usize) -> f64 {
    if u == 0 {
        return std::f64::consts::FRAC_1_SQRT_2 / 2.0;
    }
    let mean = (half * 4..half * 4 + 4)
        .map(|x| ((2 * x + 1) as f64 * u as f64 * std::f64::consts::PI / 16.0).cos())
        .sum::<f64>()
        / 4.0;
    mean / 2.0
}

pub(super) fn weights(quant: &[u16; 64]) -> [[f32; 4]; 64] {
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

/// The scan's restart intervals as byte ranges, checked against the count the frame needs.
pub(super) fn segments(jpeg: &[u8], start: usize, frame: &Frame) -> Result<Vec<(usize, usize)>, DecodeError> {
    let mut out = Vec::new();
    let (mut begin, mut i) = (start, start);
    loop {
        let Some(at) = memchr::memchr(0xFF, &jpeg[i..]) else {
            return Err(Truncated("the scan has no end (no EOI marker)"));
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
            None => return Err(Truncated("the scan has no end (no EOI marker)")),
        }
    }
    let needed = frame.mcus().div_ceil(frame.restart_interval);
    if out.len() != needed {
        return Err(Corrupt("the scan's restart intervals do not match the frame's size"));
    }
    Ok(out)
}

pub(super) fn be16(jpeg: &[u8], at: usize) -> Result<usize, DecodeError> {
    match jpeg.get(at..at + 2) {
        Some(b) => Ok(((b[0] as usize) << 8) | b[1] as usize),
        None => Err(Truncated("the header ends too soon")),
    }
}

/// Reads the markers up to the first scan.
pub(super) fn parse(jpeg: &[u8]) -> Result<Frame, DecodeError> {
    if jpeg.get(..2) != Some(&[0xFF, 0xD8]) {
        return Err(NotJpeg);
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
        let marker = *jpeg.get(i + 1).ok_or(Truncated("the header ends too soon"))?;
        let len = be16(jpeg, i + 2)?;
        let body = jpeg.get(i + 4..i + 2 + len).ok_or(Truncated("a marker segment runs past the end"))?;
        if len < 2 {
            return Err(Corrupt("a marker segment shorter than its length field"));
        }
        match marker {
            0xC0 | 0xC1 => {
                let precision = *body.first().ok_or(Corrupt("a short frame header"))?;
                if precision != 8 {
                    return Err(Unsupported::Precision(precision).into());
                }
                let height = be16(body, 1)?;
                let width = be16(body, 3)?;
                let n = *body.get(5).ok_or(Corrupt("a short frame header"))? as usize;
                if width == 0 {
                    return Err(Corrupt("a frame zero pixels wide"));
                }
                if height == 0 {
                    return Err(Unsupported::HeightLater.into());
                }
                if width * height > MAX_PIXELS {
                    return Err(Unsupported::TooLarge.into());
                }
                if n != 1 && n != 3 {
                    return Err(Unsupported::Components(n as u8).into());
                }
                let mut components = Vec::new();
                for k in 0..n {
                    let c = body.get(6 + 3 * k..9 + 3 * k).ok_or(Corrupt("a short frame header"))?;
                    let (h, v) = ((c[1] >> 4) as usize, (c[1] & 15) as usize);
                    if !(1..=2).contains(&h) || !(1..=2).contains(&v) {
                        return Err(Unsupported::Sampling.into());
                    }
                    if c[2] > 3 {
                        return Err(Corrupt("a component names a bad quantisation table"));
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
                return Err(Unsupported::Coding(marker).into());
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
                    return Err(Unsupported::MultiScan.into());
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
