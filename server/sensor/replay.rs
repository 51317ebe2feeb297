//! A recording played back as if it were the sensor.

use super::recording::{Recording, RecordingError};
use super::{Frame, SensorError, TactileSource};
use std::path::Path;
use std::time::{Duration, Instant};

/// `[replay]`: the recording played as the sensor (`hardware.sensor = "replay"`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The recording folder to play (see docs/recordings.md).
    pub path: std::path::PathBuf,
    /// Play at the recorded speed (true) or as fast as the controller polls (false).
    pub real_time: bool,
    /// Start again at the end instead of reporting the sensor lost.
    #[serde(rename = "loop")]
    pub looping: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config { path: std::path::PathBuf::new(), real_time: true, looping: true }
    }
}

impl Config {
    /// Checks that `path` is a recording; only when the replay is the sensor.
    pub fn validate(&self) -> Result<(), crate::validate::Invalid> {
        if !self.path.join("meta.json").is_file() {
            return Err(crate::validate::Invalid::new(
                "path",
                format!("\"{}\"", self.path.display()),
                "must name a recording folder (one with meta.json), e.g. data/recordings/grasp-000001",
            ));
        }
        Ok(())
    }

    /// Opens the recording for playback at the configured pace.
    pub fn open(&self) -> Result<ReplaySource, RecordingError> {
        let pace = if self.real_time { Pace::RealTime } else { Pace::AsFastAsPossible };
        ReplaySource::open(&self.path, pace, self.looping)
    }
}

/// How fast a replay runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pace {
    /// Frames come out at the times they were captured.
    RealTime,
    /// One frame per poll, stamped with the poll's time (evaluation, tests).
    AsFastAsPossible,
}

pub struct ReplaySource {
    recording: Recording,
    pace: Pace,
    looping: bool,
    next: usize,
    /// When frame 0 of the current pass is due.
    start: Option<Instant>,
    seq: u64,
}

impl ReplaySource {
    pub fn open(dir: &Path, pace: Pace, looping: bool) -> Result<ReplaySource, RecordingError> {
        let recording = Recording::open(dir)?;
        if recording.index.is_empty() {
            return Err(RecordingError::Format { path: dir.into(), why: "the recording has no frames".into() });
        }
        Ok(ReplaySource { recording, pace, looping, next: 0, start: None, seq: 0 })
    }

    pub fn recording(&self) -> &Recording {
        &self.recording
    }

    fn t(&self, i: usize) -> Duration {
        Duration::from_micros(self.recording.index[i].t_us - self.recording.index[0].t_us)
    }

    fn frame(&mut self, i: usize, captured: Instant) -> Result<Frame, SensorError> {
        let rgb = self.recording.decode_rgb(i)?;
        let m = &self.recording.meta;
        let frame = Frame {
            seq: self.seq,
            captured,
            width: m.width,
            height: m.height,
            rgb,
            truth: self.recording.index[i].truth,
        };
        self.seq += 1;
        Ok(frame)
    }
}

impl TactileSource for ReplaySource {
    fn name(&self) -> &str {
        "replay"
    }

    fn poll_frame(&mut self, now: Instant) -> Result<Option<Frame>, SensorError> {
        let n = self.recording.index.len();
        if self.next >= n {
            if !self.looping {
                return Err(SensorError::ReplayEnded { dir: self.recording.dir.clone(), frames: n });
            }
            self.next = 0;
            // The next pass starts one frame period after the last frame of this one.
            let period = if n > 1 { self.t(n - 1) / (n as u32 - 1) } else { Duration::from_millis(40) };
            self.start = self.start.map(|s| s + self.t(n - 1) + period);
        }
        match self.pace {
            Pace::AsFastAsPossible => {
                let i = self.next;
                self.next += 1;
                self.frame(i, now).map(Some)
            }
            Pace::RealTime => {
                let start = *self.start.get_or_insert(now);
                // The newest frame that is due; older due ones are skipped, as a camera drops them.
                let mut due = None;
                while self.next < n && start + self.t(self.next) <= now {
                    due = Some(self.next);
                    self.next += 1;
                }
                match due {
                    Some(i) => {
                        let captured = start + self.t(i);
                        self.frame(i, captured).map(Some)
                    }
                    None => Ok(None),
                }
            }
        }
    }

    fn wait_until(&mut self, deadline: Instant) -> bool {
        // Real time only: as fast as possible hands out one frame per poll, on the tick.
        let due = match (self.pace, self.start) {
            (Pace::RealTime, Some(start)) if self.next < self.recording.index.len() => start + self.t(self.next),
            _ => deadline,
        };
        crate::os::sleep_until(due.min(deadline));
        due < deadline
    }
}
