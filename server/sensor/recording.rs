//! The recording format: one folder per recording (a grasp, or an imported video), cheap to
//! write at 25 fps and readable with ordinary tools.
//!
//! ```text
//! <name>/
//!   meta.json        what was recorded: sensor, size, grasp/object/patient, label, frame count
//!   frames.mjpeg     the frames, JPEG (quality 92) one after another: `ffplay -f mjpeg frames.mjpeg`
//!   frames.csv       one line per frame: seq,t_us,offset,len,contact,slipping,slip_onset,
//!                    stick_ratio,normal_n,slipping_for_ms (t_us: capture time since the first
//!                    frame; the last six are the simulator's ground truth, empty for a real
//!                    sensor; the last may be missing in older recordings)
//!   telemetry.jsonl  the controller's view at each frame (state, currents, closure, touch, slip)
//! ```
//!
//! A recording is written under `<name>.partial/` and renamed to `<name>/` when complete, so a
//! crash or a failed import never leaves something that looks whole. Frames and index lines are
//! appended in order; a `.partial` folder can still be replayed up to its last complete line.

use super::{Frame, Truth};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub const FORMAT: &str = "sixthfinger-recording";
pub const VERSION: u32 = 1;
const JPEG_QUALITY: u8 = 92;

/// `meta.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub format: String,
    pub version: u32,
    /// Where the frames came from: "sim", "gelsight", or "import: <file>".
    pub sensor: String,
    pub width: u32,
    pub height: u32,
    /// Nominal frame rate of the source.
    pub fps: f64,
    pub started_unix_ms: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_id: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_id: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patient_id: Option<i64>,
    /// For imported datasets: the object's name, the grasp and camera, and the label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// For a grasp's recording: the detectors and model files (by SHA-256) that judged it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detectors: Option<crate::provenance::Provenance>,
    /// Frames in the recording (written at the end).
    pub frames: u64,
    /// Frames the writer could not keep up with (written at the end).
    pub dropped: u64,
}

impl Meta {
    pub fn new(sensor: &str, width: u32, height: u32, fps: f64) -> Meta {
        Meta {
            format: FORMAT.into(),
            version: VERSION,
            sensor: sensor.into(),
            width,
            height,
            fps,
            started_unix_ms: crate::units::unix_ms_now(),
            ..Meta::default()
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {why}")]
    Format { path: PathBuf, why: String },
}

/// A frame of a recording that does not decode: which recording, which frame, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: frame {frame} {problem}", .dir.display())]
pub struct FrameError {
    pub dir: PathBuf,
    pub frame: usize,
    pub problem: FrameProblem,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameProblem {
    /// jpeg-decoder's refusal, in its words.
    #[error("is not a readable JPEG: {0}")]
    NotJpeg(String),
    #[error("is {width}×{height} {format:?}, not the recording's RGB size")]
    WrongSize { width: u16, height: u16, format: jpeg_decoder::PixelFormat },
}

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordingError + '_ {
    move |source| RecordingError::Io { path: path.to_path_buf(), source }
}

/// The folder a partial recording is written to.
pub fn partial_path(dir: &Path) -> PathBuf {
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    dir.with_file_name(name)
}

/// The recording that is or will be `dir`: its folder, whether it is finished, and its
/// metadata; `None` where neither the folder nor its partial one holds a readable `meta.json`.
/// A writer may finish (rename the partial folder) between two reads: the finished folder is
/// looked at again after the partial one, so a recording being finished is always found.
pub fn locate(dir: &Path) -> Option<(PathBuf, bool, Meta)> {
    let read =
        |dir: &Path| -> Option<Meta> { serde_json::from_slice(&std::fs::read(dir.join("meta.json")).ok()?).ok() };
    let partial = partial_path(dir);
    if let Some(meta) = read(dir) {
        return Some((dir.to_path_buf(), true, meta));
    }
    if let Some(meta) = read(&partial) {
        return Some((partial, false, meta));
    }
    read(dir).map(|meta| (dir.to_path_buf(), true, meta))
}

/// Writes one recording; [`finish`](Self::finish) makes it whole.
pub struct RecordingWriter {
    dir: PathBuf,
    partial: PathBuf,
    meta: Meta,
    frames: BufWriter<File>,
    index: BufWriter<File>,
    telemetry: BufWriter<File>,
    offset: u64,
    first: Option<Instant>,
    jpeg: Vec<u8>,
}

impl RecordingWriter {
    /// Starts a recording that will become `dir`. Refuses to overwrite a finished one.
    pub fn create(dir: &Path, meta: Meta) -> Result<RecordingWriter, RecordingError> {
        if dir.exists() {
            return Err(RecordingError::Format { path: dir.into(), why: "a recording with this name exists".into() });
        }
        let partial = partial_path(dir);
        if partial.exists() {
            // Left by a run that died mid-recording: kept, under a name of its own.
            let mut kept = partial.clone().into_os_string();
            kept.push(format!("-{}", crate::units::unix_ms_now()));
            std::fs::rename(&partial, &kept).map_err(io_err(&partial))?;
            tracing::warn!("kept an unfinished recording as {}", std::path::Path::new(&kept).display());
        }
        std::fs::create_dir_all(&partial).map_err(io_err(&partial))?;
        let open = |name: &str| -> Result<BufWriter<File>, RecordingError> {
            let p = partial.join(name);
            Ok(BufWriter::with_capacity(1 << 16, File::create(&p).map_err(io_err(&p))?))
        };
        let (frames, mut index, telemetry) = (open("frames.mjpeg")?, open("frames.csv")?, open("telemetry.jsonl")?);
        writeln!(index, "seq,t_us,offset,len,contact,slipping,slip_onset,stick_ratio,normal_n,slipping_for_ms")
            .map_err(io_err(&partial))?;
        let w = RecordingWriter {
            dir: dir.into(),
            partial,
            meta,
            frames,
            index,
            telemetry,
            offset: 0,
            first: None,
            jpeg: Vec::with_capacity(64 << 10),
        };
        w.write_meta()?;
        Ok(w)
    }

    /// Replaces `meta.json` in one step, so that a reader never sees half of it.
    fn write_meta(&self) -> Result<(), RecordingError> {
        let p = self.partial.join("meta.json");
        let tmp = self.partial.join("meta.json.tmp");
        let json = serde_json::to_vec_pretty(&self.meta).expect("meta serialises");
        std::fs::write(&tmp, json).map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, &p).map_err(io_err(&p))
    }

    pub fn meta(&self) -> &Meta {
        &self.meta
    }

    /// Appends a frame, timed from its capture instant.
    pub fn push(&mut self, frame: &Frame, telemetry: Option<&impl Serialize>) -> Result<(), RecordingError> {
        let first = *self.first.get_or_insert(frame.captured);
        let t_us = frame.captured.saturating_duration_since(first).as_micros() as u64;
        self.push_at(frame, t_us, telemetry)
    }

    /// Appends a frame with an explicit time since the first frame (imports).
    pub fn push_at(
        &mut self,
        frame: &Frame,
        t_us: u64,
        telemetry: Option<&impl Serialize>,
    ) -> Result<(), RecordingError> {
        if (frame.width, frame.height) != (self.meta.width, self.meta.height) {
            return Err(RecordingError::Format {
                path: self.partial.clone(),
                why: format!(
                    "frame is {}×{}, the recording {}×{}",
                    frame.width, frame.height, self.meta.width, self.meta.height
                ),
            });
        }
        self.jpeg.clear();
        jpeg_encoder::Encoder::new(&mut self.jpeg, JPEG_QUALITY)
            .encode(&frame.rgb, frame.width as u16, frame.height as u16, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| RecordingError::Format { path: self.partial.clone(), why: format!("JPEG encoding: {e}") })?;
        let err = io_err(&self.partial);
        self.frames.write_all(&self.jpeg).map_err(err)?;
        let truth = match frame.truth {
            Some(t) => format!(
                "{},{},{},{:.4},{:.3},{:.1}",
                t.contact as u8, t.slipping as u8, t.slip_onset as u8, t.stick_ratio, t.normal_n, t.slipping_for_ms
            ),
            None => ",,,,,".into(),
        };
        writeln!(self.index, "{},{t_us},{},{},{truth}", self.meta.frames, self.offset, self.jpeg.len())
            .map_err(io_err(&self.partial))?;
        if let Some(t) = telemetry {
            serde_json::to_writer(&mut self.telemetry, t)
                .map_err(|e| RecordingError::Format { path: self.partial.clone(), why: e.to_string() })?;
            self.telemetry.write_all(b"\n").map_err(io_err(&self.partial))?;
        }
        self.offset += self.jpeg.len() as u64;
        self.meta.frames += 1;
        Ok(())
    }

    pub fn count_dropped(&mut self, n: u64) {
        self.meta.dropped += n;
    }

    /// Writes what is buffered to the disk (the recording stays open).
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        for w in [&mut self.frames, &mut self.index, &mut self.telemetry] {
            w.flush().map_err(io_err(&self.partial))?;
        }
        Ok(())
    }

    /// Flushes everything and renames the folder to its final name.
    pub fn finish(mut self) -> Result<PathBuf, RecordingError> {
        for w in [&mut self.frames, &mut self.index, &mut self.telemetry] {
            w.flush().map_err(io_err(&self.partial))?;
            w.get_ref().sync_data().map_err(io_err(&self.partial))?;
        }
        self.write_meta()?;
        std::fs::rename(&self.partial, &self.dir).map_err(io_err(&self.dir))?;
        Ok(self.dir.clone())
    }

    /// Throws the partial recording away (a failed import).
    pub fn abandon(self) {
        let _ = std::fs::remove_dir_all(&self.partial);
    }
}

/// One line of `frames.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IndexEntry {
    pub seq: u64,
    pub t_us: u64,
    pub offset: u64,
    pub len: u64,
    pub truth: Option<Truth>,
}

/// A recording opened for reading: its metadata, index and frame bytes.
pub struct Recording {
    pub dir: PathBuf,
    pub meta: Meta,
    pub index: Vec<IndexEntry>,
    mjpeg: Vec<u8>,
}

impl Recording {
    /// Opens a finished recording, or a `.partial` one up to its last complete frame.
    pub fn open(dir: &Path) -> Result<Recording, RecordingError> {
        let meta_path = dir.join("meta.json");
        let meta = std::fs::read(&meta_path).map_err(io_err(&meta_path))?;
        let mjpeg_path = dir.join("frames.mjpeg");
        let mjpeg = std::fs::read(&mjpeg_path).map_err(io_err(&mjpeg_path))?;
        let index_path = dir.join("frames.csv");
        let csv = std::fs::read(&index_path).map_err(io_err(&index_path))?;
        Recording::parse(dir, &meta, &csv, mjpeg)
    }

    /// A recording from the bytes of its three files (`dir` names it in errors): every index
    /// entry is checked against the frame bytes, so no later read can go out of bounds.
    pub fn parse(dir: &Path, meta: &[u8], csv: &[u8], mjpeg: Vec<u8>) -> Result<Recording, RecordingError> {
        let bad = |why: String| RecordingError::Format { path: dir.to_path_buf(), why };
        let meta: Meta = serde_json::from_slice(meta).map_err(|e| bad(format!("meta.json: {e}")))?;
        if meta.format != FORMAT || meta.version != VERSION {
            return Err(bad(format!("not a {FORMAT} v{VERSION} (found {} v{})", meta.format, meta.version)));
        }
        let csv = std::str::from_utf8(csv).map_err(|e| bad(format!("frames.csv is not text: {e}")))?;
        let mut index = Vec::new();
        for (n, line) in csv.lines().enumerate().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let num = |i: usize| f.get(i).and_then(|s| s.parse::<u64>().ok());
            let (Some(seq), Some(t_us), Some(offset), Some(len)) = (num(0), num(1), num(2), num(3)) else {
                // A torn last line of a partial recording ends it; elsewhere it is damage.
                if n + 1 == csv.lines().count() && !csv.ends_with('\n') {
                    break;
                }
                return Err(bad(format!("frames.csv line {}: cannot read \"{line}\"", n + 1)));
            };
            match offset.checked_add(len) {
                // Frame bytes not all written: a partial recording ends here.
                Some(end) if end > mjpeg.len() as u64 => break,
                Some(_) => {}
                None => {
                    return Err(bad(format!("frames.csv line {}: offset {offset} + length {len} overflows", n + 1)))
                }
            }
            if let Some(last) = index.last().map(|e: &IndexEntry| e.t_us).filter(|&last| t_us < last) {
                return Err(bad(format!(
                    "frames.csv line {}: time {t_us} µs comes before the previous frame's {last} µs",
                    n + 1
                )));
            }
            let truth = match (f.get(4), f.get(5), f.get(6), f.get(7), f.get(8)) {
                (Some(c), Some(s), Some(o), Some(r), Some(nf)) if !c.is_empty() => Some(Truth {
                    contact: *c == "1",
                    slipping: *s == "1",
                    slip_onset: *o == "1",
                    stick_ratio: r.parse().unwrap_or(0.0),
                    normal_n: nf.parse().unwrap_or(0.0),
                    slipping_for_ms: f.get(9).and_then(|v| v.parse().ok()).unwrap_or(0.0),
                }),
                _ => None,
            };
            index.push(IndexEntry { seq, t_us, offset, len, truth });
        }
        Ok(Recording { dir: dir.to_path_buf(), meta, index, mjpeg })
    }

    /// The JPEG bytes of frame `i`.
    pub fn jpeg(&self, i: usize) -> &[u8] {
        let e = &self.index[i];
        &self.mjpeg[e.offset as usize..(e.offset + e.len) as usize]
    }

    /// Decodes frame `i` to RGB8.
    pub fn decode_rgb(&self, i: usize) -> Result<Vec<u8>, FrameError> {
        let bad = |problem| FrameError { dir: self.dir.clone(), frame: i, problem };
        let mut d = jpeg_decoder::Decoder::new(self.jpeg(i));
        let rgb = d.decode().map_err(|e| bad(FrameProblem::NotJpeg(e.to_string())))?;
        let info = d.info().expect("decoded");
        if (info.width as u32, info.height as u32) != (self.meta.width, self.meta.height)
            || info.pixel_format != jpeg_decoder::PixelFormat::RGB24
        {
            let (width, height, format) = (info.width, info.height, info.pixel_format);
            return Err(bad(FrameProblem::WrongSize { width, height, format }));
        }
        Ok(rgb)
    }
}
