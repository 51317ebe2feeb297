//! Serves a [`VirtualMx64`] on a pseudo-terminal, so any Protocol 2.0 client — our driver,
//! ROBOTIS's SDK, DYNAMIXEL Wizard pointed at the path — talks to it as to a U2D2 with one servo.
//!
//! Answers leave it as `super::wire` says, with the injected line faults.

use super::mx64::VirtualMx64;
use super::Sim;
use crate::servo::mx64;
use crate::servo::protocol::{v1, Decoder};
use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A running virtual servo; it stops when dropped.
pub struct PtyServo {
    path: PathBuf,
    stop: Arc<AtomicBool>,
    join: Option<JoinHandle<()>>,
}

impl PtyServo {
    /// Opens a pty pair and serves `device` on it from a thread of its own.
    pub fn spawn(mut device: VirtualMx64, sim: Sim) -> std::io::Result<PtyServo> {
        let (mut master, slave) = serialport::TTYPort::pair().map_err(std::io::Error::other)?;
        let path = PathBuf::from(
            serialport::SerialPort::name(&slave).ok_or_else(|| std::io::Error::other("the pty has no name"))?,
        );
        // Hold the slave open without the lock `pair` put on it, so clients (our driver, the SDK,
        // a user's tools) can open and lock it; with no slave open, reads on the master fail.
        let hold = std::fs::OpenOptions::new().read(true).write(true).open(&path)?;
        drop(slave);
        serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(20)).map_err(std::io::Error::other)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        let join = std::thread::Builder::new().name("virtual-mx64".into()).spawn(move || {
            let _hold = hold;
            // The servo's own processor answers whatever the host's cores are doing: the
            // virtual one is woken first, as far as the kernel allows (`os::wakeup`).
            let _ = crate::os::wakeup::request_short_slice(crate::os::wakeup::CONTROL_SLICE);
            let mut decoder = Decoder::new();
            let mut buf = [0u8; 512];
            while !stopping.load(Ordering::Relaxed) {
                device.watch(Instant::now());
                match master.read(&mut buf) {
                    Ok(n) if device.get(&mx64::PROTOCOL_TYPE) == 1 => {
                        // Set to Protocol 1.0: answer 1.0 PINGs only, as such a servo does to
                        // a 2.0 controller's probes.
                        if let Some((id, crate::servo::protocol::inst::PING, _)) = v1::parse(&buf[..n]) {
                            if id == device.id() && !sim.at(Instant::now()).faults.servo_silent {
                                let _ = master.write_all(&v1::packet(id, 0, &[]));
                            }
                        }
                        continue;
                    }
                    Ok(n) => decoder.push(&buf[..n]),
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock) => {
                        continue
                    }
                    Err(e) => {
                        tracing::debug!("virtual MX-64 read: {e}");
                        std::thread::sleep(Duration::from_millis(5));
                        continue;
                    }
                }
                while let Some(decoded) = decoder.next_packet() {
                    let Some(a) = super::wire::answer(&mut device, &sim, decoded, Instant::now()) else { continue };
                    if !a.delay.is_zero() {
                        std::thread::sleep(a.delay);
                    }
                    if let Err(e) = master.write_all(&a.bytes) {
                        tracing::debug!("virtual MX-64 write: {e}");
                    }
                }
            }
        })?;
        Ok(PtyServo { path, stop, join: Some(join) })
    }

    /// The device path clients open (`/dev/pts/N`).
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }
}

impl Drop for PtyServo {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}
