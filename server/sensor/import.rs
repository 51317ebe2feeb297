//! `sixthfinger import`: tactile videos (AVI, XVID or anything `ffmpeg` reads) plus a labels CSV
//! into recordings (`super::recording`), e.g. the layout of the GelSight Mini slip dataset:
//!
//! ```text
//! DATASET/grasps.csv                 object,grasp,label,camera_0,camera_2
//! DATASET/<object>/<grasp>/camera_0.avi …
//! ```
//!
//! becomes `OUT/<object>/<grasp>/<camera>/` recordings with the label in `meta.json`. Videos of
//! 320×240 are taken as they are; larger ones get the GelSight preprocessing (15 % crop per
//! border, resize to 320×240). Decoding is `ffmpeg`'s (Debian package `ffmpeg`).
//!
//! A video that does not decode completely (bad data, or fewer frames than its header promises)
//! is an error naming the file and leaves nothing behind; the other videos are still imported,
//! and a re-run skips the recordings already there.

use super::recording::{Meta, RecordingWriter};
use super::{Frame, FRAME_HEIGHT, FRAME_WIDTH};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{0}: {1}")]
    Video(PathBuf, String),
    #[error("{0}: {1}")]
    Labels(PathBuf, String),
    #[error("cannot run {0}: {1}. Install it (Debian: apt-get install ffmpeg)")]
    Tool(&'static str, std::io::Error),
    #[error("{0}: {1}")]
    Output(PathBuf, String),
}

/// One row of `grasps.csv`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraspRow {
    pub object: String,
    pub grasp: String,
    pub label: String,
    /// (camera column name, video path relative to the dataset folder)
    pub videos: Vec<(String, String)>,
}

/// Reads `grasps.csv`: a header with `object,grasp,label` and one column per camera.
pub fn read_labels(csv_path: &Path) -> Result<Vec<GraspRow>, ImportError> {
    let text =
        std::fs::read_to_string(csv_path).map_err(|e| ImportError::Labels(csv_path.to_path_buf(), e.to_string()))?;
    parse_labels(csv_path, &text)
}

/// The rows of a labels file's text (`csv_path` names it in errors).
pub fn parse_labels(csv_path: &Path, text: &str) -> Result<Vec<GraspRow>, ImportError> {
    let bad = |why: String| ImportError::Labels(csv_path.to_path_buf(), why);
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().ok_or_else(|| bad("empty file".into()))?.split(',').map(str::trim).collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or_else(|| bad(format!("no `{name}` column")));
    let (object, grasp, label) = (col("object")?, col("grasp")?, col("label")?);
    let cameras: Vec<(usize, String)> = header
        .iter()
        .enumerate()
        .filter(|(i, _)| ![object, grasp, label].contains(i))
        .map(|(i, h)| (i, h.to_string()))
        .collect();
    if cameras.is_empty() {
        return Err(bad("no video columns (e.g. camera_0) besides object, grasp and label".into()));
    }
    if let Some((_, c)) = cameras.iter().find(|(_, c)| !plain_name(c)) {
        return Err(bad(format!(
            "the column name {c:?} is a folder name of the output: use a plain name such as camera_0"
        )));
    }
    lines
        .enumerate()
        .map(|(n, line)| {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != header.len() {
                return Err(bad(format!("line {}: {} fields, the header has {}", n + 2, f.len(), header.len())));
            }
            if !plain_name(f[object]) || !plain_name(f[grasp]) {
                return Err(bad(format!("line {}: object and grasp must be plain names (no / or ..)", n + 2)));
            }
            if let Some(video) = cameras.iter().map(|(i, _)| f[*i]).find(|v| !v.is_empty() && !inside(v)) {
                return Err(bad(format!(
                    "line {}: the video {video:?} must be a path inside the dataset folder (relative, without ..)",
                    n + 2
                )));
            }
            Ok(GraspRow {
                object: f[object].into(),
                grasp: f[grasp].into(),
                label: f[label].into(),
                videos: cameras
                    .iter()
                    .filter(|(i, _)| !f[*i].is_empty())
                    .map(|(i, c)| (c.clone(), f[*i].into()))
                    .collect(),
            })
        })
        .collect()
}

/// A name that is one folder of the output: not empty, no separator, not `.` or `..`, no
/// control characters.
fn plain_name(s: &str) -> bool {
    !s.is_empty() && s != "." && s != ".." && !s.contains(['/', '\\']) && !s.chars().any(char::is_control)
}

/// A relative path that stays inside the folder it is joined to.
fn inside(path: &str) -> bool {
    !path.contains('\\')
        && Path::new(path)
            .components()
            .all(|c| matches!(c, std::path::Component::Normal(_) | std::path::Component::CurDir))
}

/// What `ffprobe` says of a video's first stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Probe {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Frames the container header declares (AVI has it); `None` when unknown.
    pub frames: Option<u64>,
}

pub fn probe(video: &Path) -> Result<Probe, ImportError> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height,r_frame_rate,nb_frames"])
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(video)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| ImportError::Tool("ffprobe", e))?;
    let bad = |why: String| ImportError::Video(video.to_path_buf(), why);
    if !out.status.success() {
        return Err(bad(format!("not a readable video: {}", String::from_utf8_lossy(&out.stderr).trim())));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let get = |k: &str| text.lines().find_map(|l| l.strip_prefix(k).and_then(|r| r.strip_prefix('='))).map(str::trim);
    let (Some(w), Some(h)) = (get("width").and_then(|s| s.parse().ok()), get("height").and_then(|s| s.parse().ok()))
    else {
        return Err(bad("no video stream".into()));
    };
    let fps = get("r_frame_rate")
        .and_then(|r| r.split_once('/'))
        .and_then(|(a, b)| Some(a.parse::<f64>().ok()? / b.parse::<f64>().ok()?))
        .filter(|f| f.is_finite() && *f > 0.0)
        .unwrap_or(25.0);
    Ok(Probe { width: w, height: h, fps, frames: get("nb_frames").and_then(|s| s.parse().ok()).filter(|&n| n > 0) })
}

/// The frames of a video as ffmpeg decodes them, one by one, at the working size (320×240 RGB).
pub struct VideoFrames {
    path: PathBuf,
    probe: Probe,
    child: std::process::Child,
    stdout: std::process::ChildStdout,
    frames: u64,
}

impl VideoFrames {
    pub fn open(video: &Path) -> Result<VideoFrames, ImportError> {
        let p = probe(video)?;
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-nostdin", "-v", "error", "-xerror", "-i"]).arg(video);
        if (p.width, p.height) != (FRAME_WIDTH, FRAME_HEIGHT) {
            // A raw sensor video: the official GelSight preprocessing.
            cmd.args(["-vf", &format!("crop=iw*0.7:ih*0.7,scale={FRAME_WIDTH}:{FRAME_HEIGHT}:flags=area")]);
        }
        cmd.args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| ImportError::Tool("ffmpeg", e))?;
        let stdout = child.stdout.take().expect("piped");
        Ok(VideoFrames { path: video.to_path_buf(), probe: p, child, stdout, frames: 0 })
    }

    pub fn probe(&self) -> Probe {
        self.probe
    }

    fn bad(&self, why: String) -> ImportError {
        ImportError::Video(self.path.clone(), why)
    }

    /// Reads the next frame into `rgb` (320×240×3); false at the end of the video.
    pub fn next_into(&mut self, rgb: &mut [u8]) -> Result<bool, ImportError> {
        let mut got = 0;
        while got < rgb.len() {
            match self.stdout.read(&mut rgb[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) => return Err(self.bad(format!("reading ffmpeg's output: {e}"))),
            }
        }
        if got == 0 {
            return Ok(false);
        }
        if got < rgb.len() {
            return Err(self.bad(format!("frame {} is cut short ({got} of {} bytes)", self.frames, rgb.len())));
        }
        self.frames += 1;
        Ok(true)
    }

    /// Up to `limit` frames as owned [`Frame`]s (seq from 0), for tests and benchmarks that want a
    /// short clip in memory; the streaming paths use [`next_into`](Self::next_into).
    pub fn read_frames(&mut self, limit: usize) -> Result<Vec<Frame>, ImportError> {
        let mut out = Vec::new();
        let mut rgb = vec![0; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
        while out.len() < limit && self.next_into(&mut rgb)? {
            let seq = out.len() as u64;
            out.push(Frame {
                seq,
                captured: Instant::now(),
                width: FRAME_WIDTH,
                height: FRAME_HEIGHT,
                rgb: rgb.clone(),
                truth: None,
            });
        }
        Ok(out)
    }

    /// After the last frame: checks that ffmpeg decoded the whole video; returns the frame count.
    pub fn finish(mut self) -> Result<u64, ImportError> {
        let mut stderr = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut stderr);
        }
        let status = self.child.wait().map_err(|e| self.bad(e.to_string()))?;
        if !status.success() {
            return Err(self.bad(format!("damaged or truncated, ffmpeg cannot decode it: {}", stderr.trim())));
        }
        if self.frames == 0 {
            return Err(self.bad("no frames decoded".into()));
        }
        match self.probe.frames {
            Some(declared) if self.frames < declared => {
                Err(self.bad(format!("truncated: the header declares {declared} frames, {} decoded", self.frames)))
            }
            _ => Ok(self.frames),
        }
    }
}

impl Drop for VideoFrames {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Decodes `video` into a new recording at `dest`, labelled by `meta`; returns the frame count.
/// On any error nothing is left at `dest`.
pub fn import_video(video: &Path, dest: &Path, mut meta: Meta) -> Result<u64, ImportError> {
    let mut frames = VideoFrames::open(video)?;
    meta.fps = frames.probe().fps;
    if let Some(parent) = dest.parent() {
        std::fs::create_dir_all(parent).map_err(|e| ImportError::Output(parent.into(), e.to_string()))?;
    }
    let mut writer =
        RecordingWriter::create(dest, meta).map_err(|e| ImportError::Output(dest.into(), e.to_string()))?;
    let period_us = 1e6 / frames.probe().fps;
    let size = (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize;
    let mut frame = Frame {
        seq: 0,
        captured: Instant::now(),
        width: FRAME_WIDTH,
        height: FRAME_HEIGHT,
        rgb: vec![0; size],
        truth: None,
    };
    let result = (|| {
        while frames.next_into(&mut frame.rgb)? {
            let t_us = (frame.seq as f64 * period_us).round() as u64;
            writer.push_at(&frame, t_us, None::<&()>).map_err(|e| ImportError::Video(video.into(), e.to_string()))?;
            frame.seq += 1;
        }
        frames.finish()
    })();
    match result {
        Ok(n) => {
            writer.finish().map_err(|e| ImportError::Output(dest.into(), e.to_string()))?;
            Ok(n)
        }
        Err(e) => {
            writer.abandon();
            Err(e)
        }
    }
}

/// What an import did.
#[derive(Debug, Default)]
pub struct ImportReport {
    pub imported: Vec<(PathBuf, u64)>,
    pub skipped: Vec<PathBuf>,
    pub failed: Vec<ImportError>,
}

/// Imports every video named in `dataset/grasps.csv` into `out`.
pub fn import_dataset(
    dataset: &Path,
    out: &Path,
    mut progress: impl FnMut(&Path),
) -> Result<ImportReport, ImportError> {
    let rows = read_labels(&dataset.join("grasps.csv"))?;
    let mut report = ImportReport::default();
    for row in rows {
        for (camera, file) in &row.videos {
            let video = dataset.join(file);
            let dest = out.join(&row.object).join(&row.grasp).join(camera);
            progress(&video);
            if dest.join("meta.json").is_file() {
                report.skipped.push(dest);
                continue;
            }
            let mut meta = Meta::new(&format!("import: {file}"), FRAME_WIDTH, FRAME_HEIGHT, 25.0);
            meta.object = Some(row.object.clone());
            meta.grasp = Some(row.grasp.clone());
            meta.camera = Some(camera.clone());
            meta.label = Some(row.label.clone());
            match import_video(&video, &dest, meta) {
                Ok(n) => report.imported.push((dest, n)),
                Err(e @ ImportError::Tool(..)) => return Err(e),
                Err(e) => report.failed.push(e),
            }
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_name_their_videos() {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("grasps.csv");
        std::fs::write(
            &p,
            "object,grasp,label,camera_0,camera_2\nmug,g01,slip,mug/g01/camera_0.avi,mug/g01/camera_2.avi\n",
        )
        .unwrap();
        let rows = read_labels(&p).unwrap();
        assert_eq!(rows[0].label, "slip");
        assert_eq!(rows[0].videos[1], ("camera_2".into(), "mug/g01/camera_2.avi".into()));
    }

    #[test]
    fn bad_labels_say_where() {
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("grasps.csv");
        std::fs::write(&p, "object,grasp,camera_0\nmug,g01,x.avi\n").unwrap();
        assert!(read_labels(&p).unwrap_err().to_string().contains("no `label` column"));
        std::fs::write(&p, "object,grasp,label,camera_0\nmug,g01,slip\n").unwrap();
        assert!(read_labels(&p).unwrap_err().to_string().contains("line 2"));
        for (csv, want) in [
            ("object,grasp,label,camera_0\n../etc,g01,slip,x.avi\n", "plain names"),
            ("object,grasp,label,camera_0\nmug/../../etc,g01,slip,x.avi\n", "plain names"),
            ("object,grasp,label,camera_0\nmug,..,slip,x.avi\n", "plain names"),
            ("object,grasp,label,../camera\nmug,g01,slip,x.avi\n", "column name"),
            ("object,grasp,label,camera_0\nmug,g01,slip,../../etc/shadow\n", "inside the dataset"),
            ("object,grasp,label,camera_0\nmug,g01,slip,/etc/shadow\n", "inside the dataset"),
        ] {
            std::fs::write(&p, csv).unwrap();
            let e = read_labels(&p).unwrap_err().to_string();
            assert!(e.contains(want), "{csv:?}: {e}");
        }
        std::fs::write(&p, "object,grasp,label,camera_0\nmug,g01,slip,./mug/g01/camera_0.avi\n").unwrap();
        assert_eq!(read_labels(&p).unwrap().len(), 1);
    }
}
