//! Protocol 2.0 transactions over a serial port: one instruction out, its status packet back,
//! with a per-call timeout derived from the baud rate and packet length (as ROBOTIS's SDK does)
//! and bounded retries where repeating is harmless (reads, and writes of absolute values).

use super::protocol::{inst, DecodeError, Decoder, Packet, StatusError, BROADCAST_ID};
use std::io::{Read, Write};
use std::time::{Duration, Instant};

/// The byte transport under the bus: a real serial port, or anything that behaves like one.
pub trait Port: Send {
    fn name(&self) -> &str;
    fn baud(&self) -> u32;
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()>;
    /// Reads what is available, waiting at most until `deadline`; `Ok(0)` on timeout.
    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> std::io::Result<usize>;
    /// Drops bytes already received (stale answers, line noise).
    fn discard_input(&mut self) -> std::io::Result<()>;
}

/// A `serialport` port (a U2D2, or a pty).
pub struct SerialPort {
    port: Box<dyn serialport::SerialPort>,
    name: String,
    baud: u32,
}

impl SerialPort {
    pub fn open(path: &str, baud: u32) -> Result<SerialPort, BusError> {
        let port = serialport::new(path, baud)
            .timeout(Duration::from_millis(1))
            .open()
            .map_err(|e| BusError::Open { port: path.to_string(), reason: e.to_string() })?;
        Ok(SerialPort { port, name: path.to_string(), baud })
    }
}

impl Port for SerialPort {
    fn name(&self) -> &str {
        &self.name
    }
    fn baud(&self) -> u32 {
        self.baud
    }
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.port.write_all(bytes)?;
        self.port.flush()
    }
    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> std::io::Result<usize> {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(0);
        }
        self.port.set_timeout(left).map_err(std::io::Error::other)?;
        match self.port.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => Ok(0),
            Err(e) => Err(e),
        }
    }
    fn discard_input(&mut self) -> std::io::Result<()> {
        self.port.clear(serialport::ClearBuffer::Input).map_err(std::io::Error::other)
    }
}

/// A failed transaction, with the facts needed to act on it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BusError {
    #[error("cannot open serial port {port}: {reason}; is the U2D2 plugged in, and are you in the dialout group?")]
    Open { port: String, reason: String },
    #[error("no answer from servo ID {id} to {instruction} on {port} within {timeout_ms:.1} ms (after {attempts} attempts): check the servo's power, ID and baud rate")]
    Timeout { port: String, id: u8, instruction: &'static str, timeout_ms: f64, attempts: u32 },
    #[error("corrupted answer from servo ID {id} to {instruction} on {port}: {detail}")]
    Corrupt { port: String, id: u8, instruction: &'static str, detail: String },
    #[error("servo ID {id} refused {instruction}: {error}")]
    Status { id: u8, instruction: &'static str, error: StatusError },
    #[error("serial port {port} failed: {reason}; was the U2D2 unplugged?")]
    Io { port: String, reason: String },
}

impl BusError {
    /// Whether repeating the same transaction may succeed.
    fn transient(&self) -> bool {
        matches!(self, BusError::Timeout { .. } | BusError::Corrupt { .. })
    }
}

pub fn instruction_name(i: u8) -> &'static str {
    match i {
        inst::PING => "PING",
        inst::READ => "READ",
        inst::WRITE => "WRITE",
        inst::REG_WRITE => "REG_WRITE",
        inst::ACTION => "ACTION",
        inst::FACTORY_RESET => "FACTORY_RESET",
        inst::REBOOT => "REBOOT",
        inst::CLEAR => "CLEAR",
        inst::SYNC_READ => "SYNC_READ",
        inst::SYNC_WRITE => "SYNC_WRITE",
        inst::BULK_READ => "BULK_READ",
        inst::BULK_WRITE => "BULK_WRITE",
        _ => "instruction",
    }
}

/// A status answer: its parameters and whether the hardware alert bit was set.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Answer {
    pub params: Vec<u8>,
    pub alert: bool,
}

pub struct Bus<P: Port> {
    port: P,
    decoder: Decoder,
    tx: Vec<u8>,
    /// USB latency (the FTDI latency timer), added twice to every timeout like the SDK does.
    latency: Duration,
    /// Time allowed for the servo itself (and the host's scheduler) on top of the wire time.
    allowance: Duration,
    /// Attempts for transactions that may be repeated.
    pub attempts: u32,
}

impl<P: Port> Bus<P> {
    pub fn new(port: P, latency: Duration) -> Bus<P> {
        Bus {
            port,
            decoder: Decoder::new(),
            tx: Vec::with_capacity(64),
            latency,
            allowance: Self::SERVO_ALLOWANCE,
            attempts: 3,
        }
    }

    /// The time an answer may take, for the servo and the host's scheduler: twice what ROBOTIS's
    /// SDK allows, because a loaded control PC schedules the reading thread late.
    pub const SERVO_ALLOWANCE: Duration = Duration::from_millis(4);

    /// Changes the time allowed for the servo to answer (a virtual servo is a thread that a busy
    /// host may schedule late).
    pub fn with_allowance(mut self, allowance: Duration) -> Bus<P> {
        self.allowance = allowance;
        self
    }

    pub fn port(&self) -> &P {
        &self.port
    }

    /// Time to wait for an answer of `answer_len` bytes: the bytes on the wire at 10 bits each,
    /// the latency twice (as the SDK does), and the servo's allowance.
    pub fn timeout_for(&self, answer_len: usize) -> Duration {
        let wire = Duration::from_secs_f64(answer_len as f64 * 10.0 / self.port.baud().max(1) as f64);
        wire + self.latency * 2 + self.allowance
    }

    fn io(&self, e: std::io::Error) -> BusError {
        BusError::Io { port: self.port.name().to_string(), reason: e.to_string() }
    }

    /// Sends an instruction without waiting for an answer (broadcast writes).
    pub fn send(&mut self, id: u8, instruction: u8, params: &[u8]) -> Result<(), BusError> {
        self.tx.clear();
        Packet::instruction(id, instruction, params.to_vec()).encode_into(&mut self.tx);
        self.port.discard_input().map_err(|e| self.io(e))?;
        let tx = std::mem::take(&mut self.tx);
        let r = self.port.write_all(&tx).map_err(|e| self.io(e));
        self.tx = tx;
        r
    }

    /// One instruction and its status packet from `id`, expecting `answer_params` parameters.
    fn once(&mut self, id: u8, instruction: u8, params: &[u8], answer_params: usize) -> Result<Answer, BusError> {
        self.send(id, instruction, params)?;
        self.decoder.clear();
        let name = instruction_name(instruction);
        let timeout = self.timeout_for(11 + answer_params);
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 256];
        loop {
            while let Some(decoded) = self.decoder.next_packet() {
                match decoded {
                    Ok(p) if p.id == id && p.error.is_some() => {
                        let error = p.error.unwrap_or(0);
                        if let Some(e) = StatusError::from_code(error) {
                            return Err(BusError::Status { id, instruction: name, error: e });
                        }
                        return Ok(Answer { params: p.params, alert: error & StatusError::ALERT_BIT != 0 });
                    }
                    // Another servo's status or an echo: not ours.
                    Ok(_) => {}
                    Err(e @ (DecodeError::InvalidChecksum { .. } | DecodeError::InvalidLength(_))) => {
                        return Err(BusError::Corrupt {
                            port: self.port.name().to_string(),
                            id,
                            instruction: name,
                            detail: e.to_string(),
                        });
                    }
                }
            }
            let n = self.port.read_until(&mut buf, deadline).map_err(|e| self.io(e))?;
            if n == 0 && Instant::now() >= deadline {
                return Err(BusError::Timeout {
                    port: self.port.name().to_string(),
                    id,
                    instruction: name,
                    timeout_ms: timeout.as_secs_f64() * 1e3,
                    attempts: 1,
                });
            }
            self.decoder.push(&buf[..n]);
        }
    }

    /// A transaction that may be repeated on timeout or corruption.
    fn repeatable(&mut self, id: u8, instruction: u8, params: &[u8], answer_params: usize) -> Result<Answer, BusError> {
        let mut attempt = 1;
        loop {
            match self.once(id, instruction, params, answer_params) {
                Err(e) if e.transient() && attempt < self.attempts => attempt += 1,
                Err(BusError::Timeout { port, id, instruction, timeout_ms, .. }) => {
                    return Err(BusError::Timeout { port, id, instruction, timeout_ms, attempts: attempt });
                }
                other => return other,
            }
        }
    }

    /// PING: (model number, firmware version).
    pub fn ping(&mut self, id: u8) -> Result<(u16, u8), BusError> {
        let a = self.repeatable(id, inst::PING, &[], 3)?;
        match a.params.as_slice() {
            [lo, hi, fw] => Ok((u16::from_le_bytes([*lo, *hi]), *fw)),
            _ => Err(self.short(id, "PING", &a)),
        }
    }

    fn short(&self, id: u8, instruction: &'static str, a: &Answer) -> BusError {
        BusError::Corrupt {
            port: self.port.name().to_string(),
            id,
            instruction,
            detail: format!("unexpected answer length {}", a.params.len()),
        }
    }

    /// READ `len` bytes from `addr`.
    pub fn read(&mut self, id: u8, addr: u16, len: u16) -> Result<Answer, BusError> {
        let [a0, a1] = addr.to_le_bytes();
        let [l0, l1] = len.to_le_bytes();
        let a = self.repeatable(id, inst::READ, &[a0, a1, l0, l1], len as usize)?;
        if a.params.len() != len as usize {
            return Err(self.short(id, "READ", &a));
        }
        Ok(a)
    }

    /// WRITE `data` at `addr`; only for absolute values, so a repeat is harmless.
    pub fn write(&mut self, id: u8, addr: u16, data: &[u8]) -> Result<Answer, BusError> {
        let mut params = Vec::with_capacity(2 + data.len());
        params.extend_from_slice(&addr.to_le_bytes());
        params.extend_from_slice(data);
        self.repeatable(id, inst::WRITE, &params, 0)
    }

    /// REBOOT (not repeated: a second one would interrupt the first).
    pub fn reboot(&mut self, id: u8) -> Result<Answer, BusError> {
        self.once(id, inst::REBOOT, &[], 0)
    }

    /// Whether servo `id` answers a Protocol 1.0 PING (so it does not speak 2.0 at this baud).
    pub fn answers_protocol_1(&mut self, id: u8) -> Result<bool, BusError> {
        self.port.discard_input().map_err(|e| self.io(e))?;
        self.port.write_all(&super::protocol::v1::packet(id, inst::PING, &[])).map_err(|e| self.io(e))?;
        let deadline = Instant::now() + self.timeout_for(6);
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        while Instant::now() < deadline {
            let n = self.port.read_until(&mut buf, deadline).map_err(|e| self.io(e))?;
            got.extend_from_slice(&buf[..n]);
            if let Some((answer_id, _, _)) = super::protocol::v1::parse(&got) {
                return Ok(answer_id == id);
            }
        }
        Ok(false)
    }

    /// SYNC_READ `len` bytes at `addr` from each of `ids`; the answers in the order of `ids`.
    pub fn sync_read(&mut self, addr: u16, len: u16, ids: &[u8]) -> Result<Vec<Answer>, BusError> {
        let mut params = Vec::with_capacity(4 + ids.len());
        params.extend_from_slice(&addr.to_le_bytes());
        params.extend_from_slice(&len.to_le_bytes());
        params.extend_from_slice(ids);
        self.send(BROADCAST_ID, inst::SYNC_READ, &params)?;
        self.decoder.clear();
        let timeout = self.timeout_for(ids.len() * (11 + len as usize));
        let deadline = Instant::now() + timeout;
        let mut answers: Vec<Option<Answer>> = vec![None; ids.len()];
        let mut buf = [0u8; 256];
        while answers.iter().any(Option::is_none) {
            while let Some(decoded) = self.decoder.next_packet() {
                let p = decoded.map_err(|e| BusError::Corrupt {
                    port: self.port.name().to_string(),
                    id: BROADCAST_ID,
                    instruction: "SYNC_READ",
                    detail: e.to_string(),
                })?;
                let (Some(i), Some(error)) = (ids.iter().position(|id| *id == p.id), p.error) else { continue };
                if let Some(e) = StatusError::from_code(error) {
                    return Err(BusError::Status { id: p.id, instruction: "SYNC_READ", error: e });
                }
                if p.params.len() != len as usize {
                    return Err(BusError::Corrupt {
                        port: self.port.name().to_string(),
                        id: p.id,
                        instruction: "SYNC_READ",
                        detail: format!("unexpected answer length {}", p.params.len()),
                    });
                }
                answers[i] = Some(Answer { params: p.params, alert: error & StatusError::ALERT_BIT != 0 });
            }
            if answers.iter().all(Option::is_some) {
                break;
            }
            let n = self.port.read_until(&mut buf, deadline).map_err(|e| self.io(e))?;
            if n == 0 && Instant::now() >= deadline {
                let missing = ids.iter().zip(&answers).find(|(_, a)| a.is_none()).map(|(id, _)| *id).unwrap_or(0);
                return Err(BusError::Timeout {
                    port: self.port.name().to_string(),
                    id: missing,
                    instruction: "SYNC_READ",
                    timeout_ms: timeout.as_secs_f64() * 1e3,
                    attempts: 1,
                });
            }
            self.decoder.push(&buf[..n]);
        }
        Ok(answers.into_iter().flatten().collect())
    }

    /// SYNC_WRITE the same register of several servos (no answer).
    pub fn sync_write(&mut self, addr: u16, len: u16, items: &[(u8, &[u8])]) -> Result<(), BusError> {
        let mut params = Vec::with_capacity(4 + items.len() * (1 + len as usize));
        params.extend_from_slice(&addr.to_le_bytes());
        params.extend_from_slice(&len.to_le_bytes());
        for (id, data) in items {
            params.push(*id);
            params.extend_from_slice(data);
        }
        self.send(BROADCAST_ID, inst::SYNC_WRITE, &params)
    }
}
