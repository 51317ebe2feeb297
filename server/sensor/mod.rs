//! Tactile sensors: the [`TactileSource`] trait and the frame type every source produces.
//! Sources: cameras behind [`capture::CaptureSource`] (the GelSight Mini, the simulated camera of
//! `crate::sim::tactile`), and [`replay::ReplaySource`] over recordings.

pub mod capture;
pub mod decode;
pub mod discovery;
pub mod gelsight;
pub mod import;
pub mod jpeg;
pub mod recording;
pub mod replay;

use std::time::Instant;

/// Working image size of the perception pipeline (the GelSight Mini's official 320×240 after crop).
pub const FRAME_WIDTH: u32 = 320;
pub const FRAME_HEIGHT: u32 = 240;

/// One tactile image, RGB8, row-major, stamped at capture.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Counts frames of this source from 0; a gap means frames were dropped.
    pub seq: u64,
    /// When the source captured the image (not when it was processed).
    pub captured: Instant,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    /// What really happened at this frame, where the source knows (the simulator, recordings of it).
    pub truth: Option<Truth>,
}

/// Ground truth of one frame, exported by the simulator for training and for tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Truth {
    /// Something presses on the gel.
    pub contact: bool,
    /// Gross slip: the object slides over the gel.
    pub slipping: bool,
    /// Gross slip starts at this frame (it did not slide at the previous frame of this source).
    pub slip_onset: bool,
    /// Stick radius over contact radius (1 = all stuck, 0 = gross slip); incipient slip below 1.
    pub stick_ratio: f32,
    /// Normal force on the gel, newtons.
    pub normal_n: f32,
    /// How long the object had been sliding when this frame was exposed, ms (0 while it does
    /// not): a slip's physical onset is the frame's capture less this, which can fall between
    /// two frames. Recordings without it read 0: the onset is then the first sliding frame.
    #[serde(default)]
    pub slipping_for_ms: f32,
}

impl Frame {
    /// The RGB triple at (x, y).
    #[inline]
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Luma (0–255) at (x, y), integer Rec. 601 weights.
    #[inline]
    pub fn luma(&self, x: u32, y: u32) -> u8 {
        (luma_x256(&self.pixel(x, y)) >> 8) as u8
    }
}

/// 256 × the luma of the RGB pixel `px` starts with (integer Rec. 601 weights, 0–65 280).
#[inline]
pub fn luma_x256(px: &[u8]) -> u32 {
    px[0] as u32 * 77 + px[1] as u32 * 150 + px[2] as u32 * 29
}

/// Why the tactile sensor gives no frames, which the control thread must react to (it keeps
/// the grip and waits): each case as data, its message saying what happened and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    /// The camera would not open, or failed while streaming; its capture thread reopens it.
    #[error("tactile sensor lost: {0}")]
    Camera(#[from] capture::CameraError),
    #[error("tactile sensor lost: the camera has not delivered a frame yet")]
    NoFrameYet,
    /// A camera that stays connected but sends nothing.
    #[error("tactile sensor lost: no frame for {} ms", .0.as_millis())]
    Stalled(std::time::Duration),
    #[error("tactile sensor lost: the {0} capture thread stopped")]
    CaptureStopped(String),
    #[error(
        "tactile sensor lost: the rating thread stopped (a detector failed: see the service log); restart the service"
    )]
    RatingStopped,
    /// A frame of a replayed recording that cannot be read.
    #[error("tactile sensor lost: {0}")]
    Recording(#[from] recording::FrameError),
    #[error("tactile sensor lost: the replay of {} ended after {frames} frames", .dir.display())]
    ReplayEnded { dir: std::path::PathBuf, frames: usize },
    /// A simulated camera's frame that its decoder refused (the real sensor's path).
    #[error("tactile sensor lost: the simulated camera's frame did not decode: {0}")]
    Decode(#[from] decode::DecodeError),
    #[error("tactile sensor lost: simulated GelSight Mini unplugged (injected fault)")]
    Unplugged,
}

/// A source of tactile frames, owned and polled by the control thread.
pub trait TactileSource: Send {
    /// Short name for logs and telemetry ("sim", "gelsight", "replay").
    fn name(&self) -> &str;
    /// The newest frame captured since the last call, if any. Must not block for longer than a
    /// small fraction of a control tick.
    fn poll_frame(&mut self, now: Instant) -> Result<Option<Frame>, SensorError>;
    /// Waits until `deadline`, or less if a frame (or news of the sensor) is ready for
    /// [`poll_frame`](Self::poll_frame) before then: true when it returned early for that. The
    /// control thread waits here between ticks, so a frame is perceived when it arrives rather
    /// than at the next tick. The default just sleeps until the deadline.
    fn wait_until(&mut self, deadline: Instant) -> bool {
        crate::os::sleep_until(deadline);
        false
    }
}

/// [`TactileSource::wait_until`] for a source fed by a thread through `messages`: waits for the
/// next message until `deadline` and keeps it in `waiting`, first in line for the next poll.
pub(crate) fn wait_on<M>(messages: &std::sync::mpsc::Receiver<M>, waiting: &mut Option<M>, deadline: Instant) -> bool {
    if waiting.is_some() {
        return true;
    }
    match messages.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        Ok(m) => {
            *waiting = Some(m);
            true
        }
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => false,
        // The thread is gone: the next poll says so. Not early, or a loop that waits here
        // would spin.
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
            crate::os::sleep_until(deadline);
            false
        }
    }
}
