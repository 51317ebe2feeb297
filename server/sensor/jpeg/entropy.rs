//! The entropy-coded data: Huffman codes, the bit reader and the blocks' coefficients.

use super::header::Frame;
use super::DecodeError::{self, Corrupt, Truncated};

/// A Huffman table: codes up to [`FAST`] bits by one lookup, longer ones by length.
#[derive(Clone)]
pub(super) struct Huffman {
    /// Indexed by the next FAST bits: (code length, symbol); length 0 when the code is longer.
    pub(super) fast: Vec<(u8, u8)>,
    /// Indexed by the next FAST bits: a symbol whose code and value bits both fit in them, as
    /// value (i16) << 16 | symbol << 8 | the bits both take; 0 where they do not fit.
    pub(super) fast_value: Vec<u32>,
    /// Per length 1–16: the largest code of that length (-1: none), and where its symbols start.
    pub(super) max_code: [i32; 17],
    pub(super) offset: [i32; 17],
    pub(super) symbols: Vec<u8>,
}

pub(super) const FAST: u32 = 10;

impl Huffman {
    /// The table of `counts` codes of each length 1–16 for `symbols`, DC differences' (`dc`) or
    /// AC coefficients'.
    pub(super) fn new(counts: &[u8; 16], symbols: Vec<u8>, dc: bool) -> Result<Huffman, DecodeError> {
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
pub(super) fn extend(v: i32, n: u32) -> i32 {
    if v < 1 << (n - 1) {
        v - (1 << n) + 1
    } else {
        v
    }
}

/// The entropy-coded bits of one restart interval, stuffed zero bytes removed.
pub(super) struct Bits<'a> {
    pub(super) data: &'a [u8],
    pub(super) pos: usize,
    /// Bytes of the interval (stuffing removed) before `data`, and those read from it since.
    pub(super) base: u64,
    pub(super) loaded: u64,
    /// The next bits, most significant first; `count` of them are valid.
    pub(super) buf: u64,
    pub(super) count: u32,
    /// Zero bits made up past the end of the data.
    pub(super) padding: u32,
}

impl<'a> Bits<'a> {
    /// The bits of `data`, which starts `base` bytes (stuffing removed) into its interval.
    pub(super) fn new(data: &'a [u8], base: u64) -> Bits<'a> {
        Bits { data, pos: 0, base, loaded: 0, buf: 0, count: 0, padding: 0 }
    }

    /// The next bit's place in the interval, stuffing removed (past its end where the padding
    /// has been read).
    pub(super) fn position(&self) -> u64 {
        (self.base + self.loaded) * 8 + self.padding as u64 - self.count as u64
    }

    pub(super) fn skip_bit(&mut self) {
        if self.count == 0 {
            self.refill();
        }
        self.consume(1);
    }

    /// Tops the buffer up to at least 57 bits: eight bytes at once where none of them is 0xFF.
    #[inline]
    pub(super) fn refill(&mut self) {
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
    pub(super) fn refill_bytes(&mut self) {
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
    pub(super) fn peek(&self, n: u32) -> u32 {
        (self.buf >> (64 - n)) as u32
    }

    #[inline]
    pub(super) fn consume(&mut self, n: u32) {
        self.buf <<= n;
        self.count -= n;
    }

    #[inline]
    pub(super) fn symbol(&mut self, table: &Huffman) -> Result<u8, DecodeError> {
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
    pub(super) fn value(&mut self, n: u32) -> i32 {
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
    pub(super) fn overran(&self) -> bool {
        self.padding > self.count + 8
    }
}

/// Decodes a run of restart intervals into the MCUs from `first_mcu` on, as many as `out` holds.
pub(super) fn decode_segments(
    frame: &Frame,
    jpeg: &[u8],
    segments: &[(usize, usize)],
    first_mcu: usize,
    out: &mut [u8],
) -> Result<(), DecodeError> {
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
            return Err(Truncated("the entropy-coded data ends too soon"));
        }
    }
    Ok(())
}

/// Decodes one block: returns what its AC coefficients add to each of its 2×2 outputs, and
/// moves `predictor` on to the block's DC value. The DC term is left to [`outputs`], so that a
/// decoder that learns its predictors late ([`speculative`]) gives the very same outputs.
#[inline(always)]
pub(super) fn block(
    bits: &mut Bits,
    dc: &Huffman,
    ac: &Huffman,
    w: &[[f32; 4]; 64],
    predictor: &mut i32,
) -> Result<[f32; 4], DecodeError> {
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
pub(super) fn outputs(dc: i32, w0: &[f32; 4], ac: [f32; 4]) -> [u8; 4] {
    let d = dc as f32;
    std::array::from_fn(|i| {
        let v = (d * w0[i] + ac[i] + 128.0).clamp(0.0, 255.0);
        // Adding 2²³ leaves the rounded value in the low bits of the sum's mantissa: one add where
        // a conversion to an integer would take several instructions a lane.
        ((v + 8_388_608.0).to_bits() & 0xFF) as u8
    })
}
