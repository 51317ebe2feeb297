//! Dynamixel Protocol 2.0: packet encoding and a streaming decoder.
//!
//! | bytes | field | notes |
//! |---|---|---|
//! | `FF FF FD 00` | header | the 4th byte is reserved (0) |
//! | 1 | ID | 0–252; `FE` broadcast |
//! | 2 | LENGTH (LE) | bytes after LENGTH: instruction (+ error) + stuffed params + CRC |
//! | 1 | INSTRUCTION | `0x55` on a status packet, followed by its ERROR byte |
//! | n | PARAMS | byte-stuffed: each `FF FF FD` is sent as `FF FF FD FD` |
//! | 2 | CRC (LE) | CRC-16/BUYPASS (poly 0x8005) over header … last stuffed param |
//!
//! Source: ROBOTIS e-Manual, "DYNAMIXEL Protocol 2.0". Decoding never panics: garbage before a
//! header is skipped, a bad CRC or length resynchronises on the next header.

/// Packet header.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// The broadcast ID.
pub const BROADCAST_ID: u8 = 0xFE;
/// Largest LENGTH accepted; longer ones are treated as line noise.
pub const MAX_LENGTH: usize = 1024;

/// Instruction codes (e-Manual, Protocol 2.0 §Instruction).
pub mod inst {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const REG_WRITE: u8 = 0x04;
    pub const ACTION: u8 = 0x05;
    pub const FACTORY_RESET: u8 = 0x06;
    pub const REBOOT: u8 = 0x08;
    pub const CLEAR: u8 = 0x10;
    pub const STATUS: u8 = 0x55;
    pub const SYNC_READ: u8 = 0x82;
    pub const SYNC_WRITE: u8 = 0x83;
    pub const BULK_READ: u8 = 0x92;
    pub const BULK_WRITE: u8 = 0x93;
}

/// The low 7 bits of a status packet's ERROR byte (bit 7 is the hardware alert).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StatusError {
    ResultFail,
    Instruction,
    Crc,
    DataRange,
    DataLength,
    DataLimit,
    Access,
    Unknown(u8),
}

impl StatusError {
    pub const ALERT_BIT: u8 = 0x80;

    pub fn from_code(code: u8) -> Option<StatusError> {
        Some(match code & 0x7F {
            0 => return None,
            1 => StatusError::ResultFail,
            2 => StatusError::Instruction,
            3 => StatusError::Crc,
            4 => StatusError::DataRange,
            5 => StatusError::DataLength,
            6 => StatusError::DataLimit,
            7 => StatusError::Access,
            n => StatusError::Unknown(n),
        })
    }

    pub fn code(self) -> u8 {
        match self {
            StatusError::ResultFail => 1,
            StatusError::Instruction => 2,
            StatusError::Crc => 3,
            StatusError::DataRange => 4,
            StatusError::DataLength => 5,
            StatusError::DataLimit => 6,
            StatusError::Access => 7,
            StatusError::Unknown(n) => n & 0x7F,
        }
    }
}

impl std::fmt::Display for StatusError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StatusError::ResultFail => f.write_str("result fail: the servo could not process the instruction"),
            StatusError::Instruction => {
                f.write_str("instruction error: undefined instruction, or ACTION without REG_WRITE")
            }
            StatusError::Crc => f.write_str("CRC error: the servo received a corrupted packet"),
            StatusError::DataRange => f.write_str("data range error: the value is outside the register's range"),
            StatusError::DataLength => f.write_str("data length error: too little data for the register"),
            StatusError::DataLimit => f.write_str("data limit error: the value is beyond a configured limit"),
            StatusError::Access => {
                f.write_str("access error: read-only register, or an EEPROM register written with torque on")
            }
            StatusError::Unknown(n) => write!(f, "unknown error {n}"),
        }
    }
}

/// One decoded packet (instruction or status), parameters unstuffed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Packet {
    pub id: u8,
    pub instruction: u8,
    /// The ERROR byte of a status packet; `None` for instruction packets.
    pub error: Option<u8>,
    pub params: Vec<u8>,
}

impl Packet {
    pub fn instruction(id: u8, instruction: u8, params: Vec<u8>) -> Packet {
        Packet { id, instruction, error: None, params }
    }

    pub fn status(id: u8, error: u8, params: Vec<u8>) -> Packet {
        Packet { id, instruction: inst::STATUS, error: Some(error), params }
    }

    /// Appends the packet's wire bytes to `out`.
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        let start = out.len();
        out.extend_from_slice(&HEADER);
        out.push(self.id);
        out.extend_from_slice(&[0, 0]);
        out.push(self.instruction);
        if let Some(e) = self.error {
            out.push(e);
        }
        stuff_into(&self.params, out);
        let length = out.len() - start - 7 + 2;
        out[start + 5..start + 7].copy_from_slice(&(length as u16).to_le_bytes());
        let crc = crc16(&out[start..]);
        out.extend_from_slice(&crc.to_le_bytes());
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(14 + self.params.len());
        self.encode_into(&mut out);
        out
    }
}

/// CRC-16/BUYPASS (poly 0x8005, init 0, no reflection, no final xor), table-driven.
pub fn crc16(data: &[u8]) -> u16 {
    const TABLE: [u16; 256] = {
        let mut t = [0u16; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = (i as u16) << 8;
            let mut b = 0;
            while b < 8 {
                c = if c & 0x8000 != 0 { (c << 1) ^ 0x8005 } else { c << 1 };
                b += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    data.iter().fold(0u16, |crc, &b| (crc << 8) ^ TABLE[(((crc >> 8) as u8) ^ b) as usize])
}

/// Byte stuffing: `FF FF FD` → `FF FF FD FD`.
fn stuff_into(params: &[u8], out: &mut Vec<u8>) {
    for (i, &b) in params.iter().enumerate() {
        out.push(b);
        if b == 0xFD && i >= 2 && params[i - 1] == 0xFF && params[i - 2] == 0xFF {
            out.push(0xFD);
        }
    }
}

/// Reverses [`stuff_into`]: drops the `FD` that follows each `FF FF FD`.
fn unstuff(stuffed: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(stuffed.len());
    let mut i = 0;
    while i < stuffed.len() {
        let b = stuffed[i];
        out.push(b);
        let n = out.len();
        if b == 0xFD && n >= 3 && out[n - 2] == 0xFF && out[n - 3] == 0xFF && stuffed.get(i + 1) == Some(&0xFD) {
            i += 1;
        }
        i += 1;
    }
    out
}

/// Why bytes on the line were not a packet.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("invalid checksum from ID {id}: computed {computed:#06x}, packet says {got:#06x}")]
    InvalidChecksum { id: u8, computed: u16, got: u16 },
    #[error("invalid length {0}")]
    InvalidLength(usize),
}

/// A streaming decoder: feed it whatever the port returned, take packets out.
#[derive(Default)]
pub struct Decoder {
    buf: Vec<u8>,
}

impl Decoder {
    pub fn new() -> Decoder {
        Decoder { buf: Vec::with_capacity(256) }
    }

    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Drops everything buffered.
    pub fn clear(&mut self) {
        self.buf.clear();
    }

    /// Bytes waiting for the rest of a packet.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// The next complete packet, an error for a broken one (after which decoding goes on), or
    /// `None` until more bytes arrive.
    pub fn next_packet(&mut self) -> Option<Result<Packet, DecodeError>> {
        let start = match find_header(&self.buf) {
            Some(i) => i,
            None => {
                // Keep a possible partial header at the end.
                let keep = partial_header_suffix(&self.buf);
                self.buf.drain(..self.buf.len() - keep);
                return None;
            }
        };
        self.buf.drain(..start);
        if self.buf.len() < 7 {
            return None;
        }
        let length = u16::from_le_bytes([self.buf[5], self.buf[6]]) as usize;
        if !(3..=MAX_LENGTH).contains(&length) {
            self.buf.drain(..1);
            return Some(Err(DecodeError::InvalidLength(length)));
        }
        let total = 7 + length;
        if self.buf.len() < total {
            return None;
        }
        let computed = crc16(&self.buf[..total - 2]);
        let got = u16::from_le_bytes([self.buf[total - 2], self.buf[total - 1]]);
        if computed != got {
            let id = self.buf[4];
            self.buf.drain(..1);
            return Some(Err(DecodeError::InvalidChecksum { id, computed, got }));
        }
        let id = self.buf[4];
        let instruction = self.buf[7];
        let (error, body_start) = if instruction == inst::STATUS {
            if length < 4 {
                self.buf.drain(..total);
                return Some(Err(DecodeError::InvalidLength(length)));
            }
            (Some(self.buf[8]), 9)
        } else {
            (None, 8)
        };
        let params = unstuff(&self.buf[body_start..total - 2]);
        self.buf.drain(..total);
        Some(Ok(Packet { id, instruction, error, params }))
    }
}

/// Just enough of Protocol 1.0 (`FF FF ID LEN INST P… CHK`, CHK = ~(ID+LEN+INST+ΣP)) to tell a
/// servo that answers it: the MX-64's factory firmware, or MX(2.0) firmware set to Protocol 1.0.
pub mod v1 {
    fn checksum(body: &[u8]) -> u8 {
        !body.iter().fold(0u8, |a, b| a.wrapping_add(*b))
    }

    /// A Protocol 1.0 packet: instruction (or error, for a status) and parameters.
    pub fn packet(id: u8, instruction: u8, params: &[u8]) -> Vec<u8> {
        let mut body = vec![id, params.len() as u8 + 2, instruction];
        body.extend_from_slice(params);
        let chk = checksum(&body);
        let mut out = vec![0xFF, 0xFF];
        out.extend(body);
        out.push(chk);
        out
    }

    /// The first well-formed packet in `buf` as (id, instruction or error, params).
    pub fn parse(buf: &[u8]) -> Option<(u8, u8, Vec<u8>)> {
        let start = buf.windows(2).position(|w| w == [0xFF, 0xFF])?;
        let b = &buf[start + 2..];
        let (id, len) = (*b.first()?, *b.get(1)? as usize);
        if id == 0xFF || len < 2 || b.len() < 2 + len {
            return None;
        }
        let body = &b[..1 + len];
        (checksum(body) == b[1 + len]).then(|| (id, body[2], body[3..].to_vec()))
    }

    #[cfg(test)]
    mod tests {
        #[test]
        fn emanual_protocol_1_ping() {
            // e-Manual Protocol 1.0: PING to ID 1 is FF FF 01 02 01 FB.
            assert_eq!(super::packet(1, 0x01, &[]), vec![0xFF, 0xFF, 0x01, 0x02, 0x01, 0xFB]);
            assert_eq!(super::parse(&[0x00, 0xFF, 0xFF, 0x01, 0x02, 0x00, 0xFC]), Some((1, 0, vec![])));
        }
    }
}

fn find_header(buf: &[u8]) -> Option<usize> {
    buf.windows(4).position(|w| w == HEADER)
}

/// How many bytes at the end of `buf` could begin a header.
fn partial_header_suffix(buf: &[u8]) -> usize {
    (1..=3.min(buf.len())).rev().find(|&n| buf[buf.len() - n..] == HEADER[..n]).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    fn decode_all(bytes: &[u8]) -> Vec<Result<Packet, DecodeError>> {
        let mut d = Decoder::new();
        d.push(bytes);
        std::iter::from_fn(|| d.next_packet()).collect()
    }

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16(b"123456789"), 0xFEE8);
    }

    // The e-Manual's Protocol 2.0 examples, byte for byte.
    #[test]
    fn emanual_ping_to_id_1() {
        assert_eq!(Packet::instruction(1, inst::PING, vec![]).encode(), hex("FF FF FD 00 01 03 00 01 19 4E"));
    }

    #[test]
    fn emanual_ping_status_from_id_1() {
        // Model 1030 (0x0406), firmware 38.
        let bytes = hex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D");
        assert_eq!(Packet::status(1, 0, vec![0x06, 0x04, 0x26]).encode(), bytes);
        assert_eq!(decode_all(&bytes), vec![Ok(Packet::status(1, 0, vec![0x06, 0x04, 0x26]))]);
    }

    #[test]
    fn emanual_read_present_position() {
        // READ 4 bytes at address 132 from ID 1.
        assert_eq!(
            Packet::instruction(1, inst::READ, vec![0x84, 0x00, 0x04, 0x00]).encode(),
            hex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
        );
    }

    #[test]
    fn emanual_write_goal_position() {
        // WRITE 512 to address 116 of ID 1.
        assert_eq!(
            Packet::instruction(1, inst::WRITE, vec![0x74, 0x00, 0x00, 0x02, 0x00, 0x00]).encode(),
            hex("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")
        );
    }

    #[test]
    fn emanual_sync_read() {
        // SYNC_READ 4 bytes at 132 from IDs 1 and 2.
        assert_eq!(
            Packet::instruction(BROADCAST_ID, inst::SYNC_READ, vec![0x84, 0x00, 0x04, 0x00, 0x01, 0x02]).encode(),
            hex("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")
        );
    }

    #[test]
    fn emanual_reboot() {
        assert_eq!(Packet::instruction(1, inst::REBOOT, vec![]).encode(), hex("FF FF FD 00 01 03 00 08 2F 4E"));
    }

    #[test]
    fn stuffing_adds_fd_after_the_header_pattern() {
        let p = Packet::instruction(1, inst::WRITE, vec![0x10, 0x00, 0xFF, 0xFF, 0xFD, 0x01]);
        let wire = p.encode();
        assert_eq!(&wire[8..15], &[0x10, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x01]);
        assert_eq!(u16::from_le_bytes([wire[5], wire[6]]) as usize, 1 + 7 + 2, "LENGTH counts the stuffed bytes");
        assert_eq!(decode_all(&wire), vec![Ok(p)]);
    }

    #[test]
    fn garbage_partial_and_split_reads() {
        let p = Packet::status(3, 0, vec![1, 2, 3, 4]);
        let mut line = vec![0x00, 0xFF, 0x13, 0xFF, 0xFF];
        line.extend(p.encode());
        line.extend([0xFF, 0xFF, 0xFD]);
        let mut d = Decoder::new();
        let mut got = vec![];
        for chunk in line.chunks(3) {
            d.push(chunk);
            while let Some(r) = d.next_packet() {
                got.push(r);
            }
        }
        assert_eq!(got, vec![Ok(p)]);
        assert_eq!(d.buffered(), 3, "a trailing partial header waits for more bytes");
    }

    #[test]
    fn corrupted_crc_is_reported_then_the_next_packet_decodes() {
        let mut bad = Packet::status(1, 0, vec![9]).encode();
        let n = bad.len();
        bad[n - 1] ^= 0xFF;
        let good = Packet::status(2, 0, vec![8]);
        bad.extend(good.encode());
        let out = decode_all(&bad);
        assert!(matches!(out[0], Err(DecodeError::InvalidChecksum { .. })), "{out:?}");
        assert_eq!(out.last().unwrap(), &Ok(good));
    }

    #[test]
    fn status_error_byte() {
        assert_eq!(StatusError::from_code(0x80 | 7), Some(StatusError::Access));
        assert_eq!(StatusError::from_code(0x80), None, "alert bit alone is no error");
        assert_eq!(StatusError::from_code(4).unwrap().code(), 4);
    }

    proptest! {
        // The decoder's fuzz target: line noise rich in header and stuffing bytes, fed in random
        // chunks, must never panic or loop.
        #![proptest_config(ProptestConfig::with_cases(20_000))]
        #[test]
        fn never_panics_on_noise(noise in proptest::collection::vec(prop_oneof![Just(0xFFu8), Just(0xFD), Just(0x00), any::<u8>()], 0..512),
                                 chunk in 1usize..64) {
            let mut d = Decoder::new();
            let mut n = 0;
            for piece in noise.chunks(chunk) {
                d.push(piece);
                while d.next_packet().is_some() {
                    n += 1;
                    prop_assert!(n <= noise.len());
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn decode_of_encode_is_identity(id in 0u8..=0xFE, instruction in any::<u8>(), error in proptest::option::of(any::<u8>()),
                                        params in proptest::collection::vec(prop_oneof![Just(0xFFu8), Just(0xFD), any::<u8>()], 0..64)) {
            let instruction = if error.is_some() { inst::STATUS } else if instruction == inst::STATUS { inst::READ } else { instruction };
            let p = Packet { id, instruction, error, params };
            prop_assert_eq!(decode_all(&p.encode()), vec![Ok(p)]);
        }


        #[test]
        fn a_packet_survives_surrounding_noise(prefix in proptest::collection::vec(0u8..0xFD, 0..32), params in proptest::collection::vec(any::<u8>(), 0..32)) {
            let p = Packet::status(1, 0, params);
            let mut line = prefix;
            line.extend(p.encode());
            let out: Vec<_> = decode_all(&line).into_iter().filter_map(Result::ok).collect();
            prop_assert_eq!(out, vec![p]);
        }
    }
}
