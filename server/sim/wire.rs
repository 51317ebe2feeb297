//! The virtual MX-64 on the wire: how an answer leaves it (the injected line faults, the return
//! delay), shared by the pty of the simulated service ([`super::pty`]) and the in-process port of
//! the closed-loop evaluation ([`InProcessServo`]), which the real driver uses as it uses a U2D2.
//!
//! Injected faults act on the wire: `servo_silent` drops every answer, `servo_lose_answers`
//! drops the next few, `servo_corrupt_crc` breaks the CRC of each answer. The in-process port
//! can also fail as a pulled U2D2 does ([`PortFault`]).

use super::mx64::VirtualMx64;
use super::Sim;
use crate::clock::VirtualClock;
use crate::servo::bus::Port;
use crate::servo::mx64;
use crate::servo::protocol::{DecodeError, Decoder, Packet};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// An answer as it goes out: its bytes, after the servo's Return Delay Time.
pub struct WireAnswer {
    pub bytes: Vec<u8>,
    pub delay: Duration,
}

/// What `device` puts on the wire at `now` for one decoded packet, with the sim's line faults.
pub fn answer(
    device: &mut VirtualMx64,
    sim: &Sim,
    decoded: Result<Packet, DecodeError>,
    now: Instant,
) -> Option<WireAnswer> {
    let reply = match decoded {
        Ok(p) => device.handle(&p, now),
        Err(DecodeError::InvalidChecksum { id, .. }) if id == device.id() => Some(device.crc_error()),
        Err(_) => None,
    };
    let (faults, lost) = {
        let mut s = sim.at(now);
        let lost = s.faults.servo_lose_answers > 0;
        s.faults.servo_lose_answers = s.faults.servo_lose_answers.saturating_sub(1);
        (s.faults, lost)
    };
    let reply = reply.filter(|_| !faults.servo_silent && !lost)?;
    let mut bytes = reply.encode();
    if faults.servo_corrupt_crc {
        let n = bytes.len();
        bytes[n - 1] ^= 0x5A;
    }
    let delay = Duration::from_micros(device.get(&mx64::RETURN_DELAY_TIME) as u64 * 2);
    Some(WireAnswer { bytes, delay })
}

/// Makes the in-process port fail as a U2D2 pulled from its USB socket does, while set.
#[derive(Clone, Debug, Default)]
pub struct PortFault(Arc<AtomicBool>);

impl PortFault {
    pub fn set(&self, failing: bool) {
        self.0.store(failing, Ordering::Relaxed);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// The virtual MX-64 behind a [`Port`] in this process, on a virtual clock: each transfer takes
/// its bytes' time on the wire at `baud` plus the USB `latency` once per answer, and a lost
/// answer costs the driver its whole timeout in wall time, as on a real port.
pub struct InProcessServo {
    device: VirtualMx64,
    sim: Sim,
    clock: VirtualClock,
    decoder: Decoder,
    pending: VecDeque<u8>,
    baud: u32,
    latency: Duration,
    fault: PortFault,
}

impl InProcessServo {
    pub fn new(device: VirtualMx64, sim: Sim, clock: VirtualClock, baud: u32, latency: Duration) -> InProcessServo {
        InProcessServo {
            device,
            sim,
            clock,
            decoder: Decoder::new(),
            pending: VecDeque::new(),
            baud,
            latency,
            fault: PortFault::default(),
        }
    }

    /// The switch that makes this port fail.
    pub fn fault(&self) -> PortFault {
        self.fault.clone()
    }

    fn wire(&self, bytes: usize) -> Duration {
        Duration::from_secs_f64(bytes as f64 * 10.0 / self.baud as f64)
    }

    fn check(&self) -> std::io::Result<()> {
        if self.fault.is_set() {
            return Err(std::io::Error::other("Input/output error (os error 5): the device went away"));
        }
        Ok(())
    }
}

impl Port for InProcessServo {
    fn name(&self) -> &str {
        "in-process virtual MX-64"
    }
    fn baud(&self) -> u32 {
        self.baud
    }
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.check()?;
        self.clock.pass(self.wire(bytes.len()));
        self.decoder.push(bytes);
        while let Some(decoded) = self.decoder.next_packet() {
            if let Some(a) = answer(&mut self.device, &self.sim, decoded, self.clock.now()) {
                self.clock.pass(a.delay + self.latency + self.wire(a.bytes.len()));
                self.pending.extend(a.bytes);
            }
        }
        Ok(())
    }
    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> std::io::Result<usize> {
        self.check()?;
        if self.pending.is_empty() {
            // The driver waits out its timeout in wall time, which the virtual clock does not
            // count as work: it is told, in whole milliseconds on a pure clock so that a pure run
            // stays exact.
            let wait = deadline.saturating_duration_since(Instant::now());
            std::thread::sleep(wait);
            self.clock.pass(if self.clock.counts_work() {
                wait
            } else {
                Duration::from_millis((wait.as_micros() as u64).div_ceil(1000))
            });
            return Ok(0);
        }
        let n = buf.len().min(self.pending.len());
        for (b, p) in buf.iter_mut().zip(self.pending.drain(..n)) {
            *b = p;
        }
        Ok(n)
    }
    fn discard_input(&mut self) -> std::io::Result<()> {
        self.check()?;
        self.pending.clear();
        Ok(())
    }
}
