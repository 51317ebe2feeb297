//! Every grasp recorded as a tactile recording (`crate::sensor::recording`), written on a thread
//! of its own: the control thread only hands over an `Arc` of each frame with a few numbers and
//! never waits. When the writer falls behind, frames are dropped and counted in `meta.json`.

use super::grasp::GraspState;
use crate::sensor::recording::{Meta, RecordingWriter};
use crate::sensor::Frame;
use crate::units::{Closure, Milliamps};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

/// `[recording]`: whether and where each grasp is recorded.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Record every grasp's tactile frames and telemetry.
    pub enabled: bool,
    /// Folder of the recordings; relative paths are inside `server.data_dir`.
    pub dir: PathBuf,
    /// Recording stops (with a dashboard alarm) while the disk has less free space than this,
    /// MB; the trials and their records are still saved.
    pub min_free_mb: u64,
    /// Finished recordings older than this many days are deleted (0: kept however old).
    pub keep_days: u32,
    /// The oldest finished recordings are deleted while all together take more than this, MB
    /// (0: no limit). Unfinished (`.partial`) recordings are never deleted.
    pub max_total_mb: u64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            enabled: true,
            dir: PathBuf::from("recordings"),
            min_free_mb: 1024,
            keep_days: 365,
            max_total_mb: 50_000,
        }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), crate::validate::Invalid> {
        use crate::validate::in_range;
        in_range("min_free_mb", self.min_free_mb, 0, 1 << 40)?;
        in_range("keep_days", self.keep_days, 0, 36_500)?;
        in_range("max_total_mb", self.max_total_mb, 0, 1 << 40)
    }

    fn limits(&self) -> Limits {
        const MB: u64 = 1 << 20;
        Limits {
            min_free: self.min_free_mb.saturating_mul(MB),
            keep: (self.keep_days > 0).then(|| Duration::from_secs(self.keep_days as u64 * 86_400)),
            max_total: (self.max_total_mb > 0).then(|| self.max_total_mb.saturating_mul(MB)),
        }
    }
}

/// The recorder's disk limits, in bytes.
#[derive(Clone, Copy, Debug)]
struct Limits {
    min_free: u64,
    keep: Option<Duration>,
    max_total: Option<u64>,
}

/// Frames between two checks of the free space while recording (10 s at 25 fps).
const FREE_CHECK_EVERY: u64 = 250;

/// Why recording is stopped, or `None`: the free space at `root` against the floor.
fn low_space(root: &Path, min_free: u64) -> Option<String> {
    let free = match fs4::available_space(root) {
        Ok(free) => free,
        Err(e) => return Some(format!("cannot read the free space of {} ({e}): recording stopped", root.display())),
    };
    (free < min_free).then(|| {
        format!(
            "recording stopped: {} MB free on the disk of {}, under the floor of {} MB ([recording] min_free_mb); \
             trials are still saved. Free some space (old recordings).",
            free >> 20,
            root.display(),
            min_free >> 20
        )
    })
}

/// Deletes the finished recordings past their age, then the oldest while all take more than
/// the limit. Unfinished ones (`.partial`) are never touched.
fn prune(root: &Path, limits: Limits) {
    let Ok(entries) = std::fs::read_dir(root) else { return };
    let mut finished: Vec<(PathBuf, std::time::SystemTime, u64)> = entries
        .filter_map(|e| e.ok())
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.starts_with("grasp-") && !name.contains(".partial") && e.path().join("meta.json").is_file()
        })
        .map(|e| {
            let modified = e.metadata().and_then(|m| m.modified()).unwrap_or(std::time::SystemTime::UNIX_EPOCH);
            let size = folder_size(&e.path());
            (e.path(), modified, size)
        })
        .collect();
    finished.sort_by_key(|(path, ..)| path.clone());
    let mut total: u64 = finished.iter().map(|(.., size)| size).sum();
    let now = std::time::SystemTime::now();
    for (path, modified, size) in finished {
        let too_old = limits.keep.is_some_and(|keep| now.duration_since(modified).is_ok_and(|age| age > keep));
        let too_much = limits.max_total.is_some_and(|max| total > max);
        if !(too_old || too_much) {
            continue;
        }
        match std::fs::remove_dir_all(&path) {
            Ok(()) => {
                total -= size;
                let why = if too_old { "older than [recording] keep_days" } else { "over [recording] max_total_mb" };
                tracing::info!("deleted the recording {} ({why})", path.display());
            }
            Err(e) => tracing::warn!("cannot delete the old recording {}: {e}", path.display()),
        }
    }
}

/// Bytes of the files in `dir` (a recording's folder).
pub fn folder_size(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|entries| entries.filter_map(|e| e.ok()?.metadata().ok()).map(|m| m.len()).sum())
        .unwrap_or(0)
}

/// The controller's view at one frame, a line of `telemetry.jsonl`.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FrameTelemetry {
    pub seq: u64,
    pub t_ms: u64,
    pub state: GraspState,
    pub goal_current_ma: Milliamps,
    pub present_current_ma: Milliamps,
    pub closure: Closure,
    pub touch: f32,
    pub slip: f32,
    pub in_contact: bool,
    pub slipping: bool,
}

enum Message {
    Start { grasp_id: i64, meta: Box<Meta> },
    Frame { grasp_id: i64, frame: Arc<Frame>, telemetry: FrameTelemetry, dropped_before: u64 },
    End { grasp_id: i64 },
}

/// The folder of a grasp's recording under the recordings root.
pub fn grasp_dir(root: &Path, grasp_id: i64) -> PathBuf {
    root.join(format!("grasp-{grasp_id:06}"))
}

/// The control thread's end of the recorder.
pub struct TrialRecorder {
    tx: Option<SyncSender<Message>>,
    writer: Option<std::thread::JoinHandle<()>>,
    dropped: u64,
    alarm: Arc<std::sync::Mutex<Option<String>>>,
}

impl Drop for TrialRecorder {
    /// Lets the writer save what is queued before the service exits.
    fn drop(&mut self) {
        self.tx.take();
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

/// After this long without a message, what is buffered goes to the disk. The recording stays
/// open: a sensor gap does not split a grasp's recording; the grasp's end, or the next grasp's
/// start (should the end have been lost), closes it.
const IDLE_FLUSH: Duration = Duration::from_secs(2);

/// A recording being written is flushed every this many frames (a second at 25 fps).
const FLUSH_EVERY: u64 = 25;

/// One past the largest grasp id that has a recording (finished, partial, or kept partial), so
/// that a grasp whose database row never committed does not have its id, and its recording's
/// folder, used again.
pub fn next_grasp_id_after(root: &Path) -> i64 {
    let Ok(entries) = std::fs::read_dir(root) else { return 1 };
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let digits: String = name.strip_prefix("grasp-")?.chars().take_while(char::is_ascii_digit).collect();
            digits.parse::<i64>().ok()
        })
        .max()
        .map_or(1, |id| id + 1)
}

impl TrialRecorder {
    /// Starts the writer thread; recordings go to `root/grasp-NNNNNN/`.
    pub fn spawn(root: PathBuf, config: &Config) -> std::io::Result<TrialRecorder> {
        std::fs::create_dir_all(&root)?;
        let limits = config.limits();
        let alarm = Arc::new(std::sync::Mutex::new(low_space(&root, limits.min_free)));
        // About five seconds of frames at 25 fps: room for a slow disk, bounded memory.
        let (tx, rx) = sync_channel(128);
        let shared = alarm.clone();
        let writer = std::thread::Builder::new().name("recorder".into()).spawn(move || {
            prune(&root, limits);
            write_loop(&root, rx, limits, &shared)
        })?;
        Ok(TrialRecorder { tx: Some(tx), writer: Some(writer), dropped: 0, alarm })
    }

    /// Why recording is stopped (a disk under its free-space floor), for the dashboard.
    pub fn alarm(&self) -> Option<String> {
        self.alarm.lock().map(|a| a.clone()).unwrap_or(None)
    }

    pub fn start(&mut self, grasp_id: i64, meta: Meta) {
        self.dropped = 0;
        self.send(Message::Start { grasp_id, meta: Box::new(meta) });
    }

    pub fn frame(&mut self, grasp_id: i64, frame: &Arc<Frame>, telemetry: FrameTelemetry) {
        let m = Message::Frame { grasp_id, frame: frame.clone(), telemetry, dropped_before: self.dropped };
        let Some(tx) = &self.tx else { return };
        match tx.try_send(m) {
            Ok(()) => self.dropped = 0,
            Err(TrySendError::Full(_)) => self.dropped += 1,
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    pub fn end(&mut self, grasp_id: i64) {
        self.send(Message::End { grasp_id });
    }

    fn send(&mut self, m: Message) {
        if let Some(Err(TrySendError::Full(_))) = self.tx.as_ref().map(|tx| tx.try_send(m)) {
            tracing::warn!("the recorder is behind; a grasp recording may be incomplete");
        }
    }
}

struct Current {
    grasp_id: i64,
    writer: RecordingWriter,
    failed: bool,
}

fn finish(current: Option<Current>) {
    if let Some(c) = current {
        let frames = c.writer.meta().frames;
        match c.writer.finish() {
            Ok(dir) => tracing::info!(grasp = c.grasp_id, frames, dir = %dir.display(), "grasp recording saved"),
            Err(e) => tracing::error!(grasp = c.grasp_id, "could not save the grasp recording: {e}"),
        }
    }
}

fn write_loop(root: &Path, rx: Receiver<Message>, limits: Limits, alarm: &std::sync::Mutex<Option<String>>) {
    // Checks the free space, publishes the alarm, and says whether recording may go on.
    let space_ok = || {
        let low = low_space(root, limits.min_free);
        if let Some(why) = &low {
            tracing::error!("{why}");
        }
        let ok = low.is_none();
        if let Ok(mut a) = alarm.lock() {
            *a = low;
        }
        ok
    };
    let finish = |current: Option<Current>| {
        let done = current.is_some();
        finish(current);
        if done {
            prune(root, limits);
        }
    };
    let mut current: Option<Current> = None;
    // A grasp whose recording could not be opened: not tried again on its every frame.
    let mut refused: Option<i64> = None;
    let open = |grasp_id: i64, meta: Meta| -> Option<Current> {
        match RecordingWriter::create(&grasp_dir(root, grasp_id), meta) {
            Ok(writer) => Some(Current { grasp_id, writer, failed: false }),
            Err(e) => {
                tracing::error!(grasp = grasp_id, "cannot record the grasp: {e}");
                None
            }
        }
    };
    loop {
        let m = match rx.recv_timeout(IDLE_FLUSH) {
            Ok(m) => m,
            Err(RecvTimeoutError::Timeout) => {
                if let Some(c) = current.as_mut().filter(|c| !c.failed) {
                    if let Err(e) = c.writer.flush() {
                        tracing::error!(grasp = c.grasp_id, "grasp recording stopped: {e}");
                        c.failed = true;
                    }
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => break,
        };
        match m {
            Message::Start { grasp_id, meta } => {
                finish(current.take());
                current = if space_ok() { open(grasp_id, *meta) } else { None };
                refused = current.is_none().then_some(grasp_id);
            }
            Message::Frame { grasp_id, frame, telemetry, dropped_before } => {
                if refused == Some(grasp_id) {
                    continue;
                }
                if current.as_ref().map(|c| c.grasp_id) != Some(grasp_id) {
                    // The Start message was lost: record with what the frame tells.
                    finish(current.take());
                    let mut meta = Meta::new("unknown", frame.width, frame.height, 25.0);
                    meta.grasp_id = Some(grasp_id);
                    current = open(grasp_id, meta);
                    refused = current.is_none().then_some(grasp_id);
                }
                if current.as_ref().is_some_and(|c| c.writer.meta().frames % FREE_CHECK_EVERY == FREE_CHECK_EVERY - 1)
                    && !space_ok()
                {
                    // The disk is filling: what was recorded so far is kept, as a whole recording.
                    finish(current.take());
                    refused = Some(grasp_id);
                    continue;
                }
                if let Some(c) = current.as_mut().filter(|c| !c.failed) {
                    c.writer.count_dropped(dropped_before);
                    let pushed = c.writer.push(&frame, Some(&telemetry));
                    // Handed to the OS every second of frames: a service that dies mid-grasp
                    // leaves a recording that ends at most a second before it did.
                    let flushed = match pushed {
                        Ok(()) if c.writer.meta().frames % FLUSH_EVERY == 0 => c.writer.flush(),
                        other => other,
                    };
                    if let Err(e) = flushed {
                        tracing::error!(grasp = grasp_id, "grasp recording stopped: {e}");
                        c.failed = true;
                    }
                }
            }
            Message::End { grasp_id } => {
                if current.as_ref().map(|c| c.grasp_id) == Some(grasp_id) {
                    finish(current.take());
                }
            }
        }
    }
    finish(current.take());
}
