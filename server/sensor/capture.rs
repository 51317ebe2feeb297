//! Capture from a camera on its own thread, with reconnection.
//!
//! A [`Camera`] is opened, read frame by frame and, when it fails (cable pulled, device gone),
//! closed and opened again with a growing back-off. The thread tells the control thread what
//! happened through a short queue; [`CaptureSource`] turns that into the [`TactileSource`]
//! contract: the newest frame, or `Err(SensorError::Lost)` while the camera is gone. The control
//! thread keeps the grip during the gap and resumes on the next frame, without a restart.
//!
//! The GelSight Mini (`super::gelsight`, cargo feature `gelsight`) and the simulated camera
//! (`crate::sim::tactile`) both run through this code, so the simulator's unplug fault exercises
//! the same reconnection path as a real cable.

use super::{Frame, SensorError, TactileSource};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One image as the camera delivered it, already at the working size.
pub struct Captured {
    pub captured: Instant,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    pub truth: Option<super::Truth>,
}

/// What went wrong with a camera, as the capture thread tells it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// No device matches the configured selector (the message lists what is present).
    #[error("{0}")]
    NotFound(String),
    #[error("{} is not a /dev/videoN node", .0.display())]
    NotAVideoNode(std::path::PathBuf),
    /// The device is there but would not open or start streaming (`why`: the driver's words).
    #[error("cannot {step} {} ({name}): {why}", .device.display())]
    Open { step: &'static str, device: std::path::PathBuf, name: String, why: String },
    #[error("camera read failed: {0}")]
    Read(String),
    /// Frames that do not decode, one after another: the stream is broken.
    #[error("{count} bad frames in a row from the camera: {last}")]
    BadFrames { count: u32, last: String },
    #[error("grab before open")]
    NotOpen,
    /// The simulator's unplug fault.
    #[error("simulated GelSight Mini unplugged (injected fault){}", if *.opening { ": no such device" } else { "" })]
    Unplugged { opening: bool },
}

/// A camera device the capture thread opens, reads and reopens. It lives on that thread only
/// (camera handles such as nokhwa's are not `Send`).
pub trait Camera {
    /// Opens (or reopens) the device; on success, says which device it found.
    fn open(&mut self) -> Result<String, CameraError>;
    /// Blocks until the next frame. An error means the device is gone or broken: the capture
    /// thread closes it and reconnects. It should not block much longer than a frame period.
    fn grab(&mut self) -> Result<Captured, CameraError>;
    /// Releases the device (called before every reopen).
    fn close(&mut self);
}

/// How the capture thread waits between attempts to reopen a lost camera.
#[derive(Clone, Copy, Debug)]
pub struct Backoff {
    pub first: Duration,
    pub max: Duration,
}

impl Backoff {
    /// The wait before attempt `n` (0-based): doubling from `first`, capped at `max`.
    pub fn delay(&self, attempt: u32) -> Duration {
        self.first.saturating_mul(1u32 << attempt.min(16)).min(self.max)
    }
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff { first: Duration::from_millis(20), max: Duration::from_secs(1) }
    }
}

enum Message {
    Frame(Frame),
    Lost(CameraError),
}

/// A camera captured on its own thread; the thread ends when this source is dropped.
pub struct CaptureSource {
    name: String,
    messages: Receiver<Message>,
    /// A message [`wait_until`](TactileSource::wait_until) took off the queue, first in line.
    waiting: Option<Message>,
    stop: Arc<AtomicBool>,
    /// Why the camera is gone, while it is.
    lost: Option<SensorError>,
    /// A frame must arrive within this time once connected, or the camera counts as lost.
    stall: Option<Duration>,
    last_frame: Option<Instant>,
}

impl CaptureSource {
    /// Starts capturing from `camera`. `stall`: declare the camera lost when no frame arrives for
    /// this long (a hung device that returns no error); `None` leaves that to the control thread.
    /// `make` builds the camera on the capture thread.
    pub fn spawn<C: Camera>(
        name: &str,
        make: impl FnOnce() -> C + Send + 'static,
        backoff: Backoff,
        stall: Option<Duration>,
    ) -> CaptureSource {
        let (tx, messages) = sync_channel::<Message>(4);
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = stop.clone();
        std::thread::Builder::new()
            .name(format!("{name}-capture"))
            .spawn(move || capture_loop(make(), tx, stop_thread, backoff))
            .expect("cannot start a camera capture thread");
        CaptureSource {
            name: name.to_string(),
            messages,
            waiting: None,
            stop,
            lost: Some(SensorError::NoFrameYet),
            stall,
            last_frame: None,
        }
    }
}

impl Drop for CaptureSource {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn capture_loop(mut camera: impl Camera, tx: SyncSender<Message>, stop: Arc<AtomicBool>, backoff: Backoff) {
    let mut seq = 0u64;
    let mut attempt = 0u32;
    // Status messages must not be lost behind frames: they wait for room (the queue is short and
    // drained every control tick), frames are dropped when it is full, as a camera would.
    let send_status = |m: Message| tx.send(m).is_ok();
    while !stop.load(Ordering::Relaxed) {
        match camera.open() {
            Ok(device) => {
                tracing::info!(%device, "camera opened");
            }
            Err(why) => {
                if attempt == 0 {
                    tracing::warn!("cannot open the camera: {why}; retrying");
                    if !send_status(Message::Lost(why)) {
                        return;
                    }
                }
                std::thread::sleep(backoff.delay(attempt));
                attempt += 1;
                continue;
            }
        }
        let why = loop {
            if stop.load(Ordering::Relaxed) {
                camera.close();
                return;
            }
            match camera.grab() {
                Ok(c) => {
                    let frame = Frame {
                        seq,
                        captured: c.captured,
                        width: c.width,
                        height: c.height,
                        rgb: c.rgb,
                        truth: c.truth,
                    };
                    seq += 1;
                    match tx.try_send(Message::Frame(frame)) {
                        Ok(()) | Err(TrySendError::Full(_)) => {}
                        Err(TrySendError::Disconnected(_)) => return,
                    }
                }
                Err(why) => break why,
            }
        };
        tracing::warn!("camera lost: {why}; reconnecting");
        camera.close();
        if !send_status(Message::Lost(why)) {
            return;
        }
        std::thread::sleep(backoff.delay(0));
        attempt = 1;
    }
    camera.close();
}

impl TactileSource for CaptureSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll_frame(&mut self, now: Instant) -> Result<Option<Frame>, SensorError> {
        let mut newest = None;
        loop {
            let next = match self.waiting.take() {
                Some(m) => Ok(m),
                None => self.messages.try_recv(),
            };
            match next {
                Ok(Message::Frame(f)) => {
                    self.lost = None;
                    self.last_frame = Some(f.captured);
                    newest = Some(f);
                }
                Ok(Message::Lost(why)) => {
                    self.lost = Some(why.into());
                    newest = None;
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    return Err(SensorError::CaptureStopped(self.name.clone()));
                }
            }
        }
        if newest.is_some() {
            return Ok(newest);
        }
        if let Some(why) = &self.lost {
            return Err(why.clone());
        }
        if let (Some(stall), Some(last)) = (self.stall, self.last_frame) {
            let silent = now.saturating_duration_since(last);
            if silent > stall {
                return Err(SensorError::Stalled(silent));
            }
        }
        Ok(None)
    }

    fn wait_until(&mut self, deadline: Instant) -> bool {
        super::wait_on(&self.messages, &mut self.waiting, deadline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_its_cap() {
        let b = Backoff { first: Duration::from_millis(20), max: Duration::from_millis(500) };
        let d: Vec<u128> = (0..7).map(|a| b.delay(a).as_millis()).collect();
        assert_eq!(d, [20, 40, 80, 160, 320, 500, 500]);
        assert_eq!(b.delay(40), Duration::from_millis(500), "no overflow for long outages");
    }
}
