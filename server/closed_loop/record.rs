//! The closed-loop grasps recorded as a labelled dataset, laid out as the real recordings are
//! (`grasps.csv` with `object,grasp,label,camera_0`, one video per grasp), so that `eval slip`,
//! `eval features` and the training scripts read it as they read those. Each video is the frames
//! exactly as the detectors saw them, losslessly (FFV1 in AVI, written by `ffmpeg`), and beside it
//! `<grasp>.truth.csv` holds each frame's ground truth.

use crate::eval::EvalError;
use crate::sensor::{Frame, FRAME_HEIGHT, FRAME_WIDTH};
use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

/// Objects of the recorded dataset are named like this, so that they never share a name (and
/// a cross-validation fold) with a real object.
pub const PREFIX: &str = "sim_";

/// One line of `grasps.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub object: String,
    pub grasp: String,
    pub label: &'static str,
    pub video: String,
}

/// The dataset's name of an evaluation object: `sim_` and the name, spaces as `_`.
pub fn object_name(object: &str) -> String {
    format!("{PREFIX}{}", object.replace(' ', "_"))
}

/// `slip` if the object slid over the gel in any frame, else `stable`: the truth, per grasp,
/// as the real recordings are labelled.
pub fn label(frames: &[Frame]) -> &'static str {
    if frames.iter().any(|f| f.truth.is_some_and(|t| t.contact && t.slipping)) {
        "slip"
    } else {
        "stable"
    }
}

/// Refuses a folder that already holds something: a recorded dataset is written whole, never
/// mixed with an older one.
pub fn check_empty(root: &Path) -> Result<(), EvalError> {
    match std::fs::read_dir(root).map(|mut entries| entries.next().is_some()) {
        Ok(true) => Err(EvalError::Dataset(format!(
            "--record {}: the folder is not empty; name a new or empty folder for the recorded grasps",
            root.display()
        ))),
        Ok(false) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(EvalError::File(root.into(), e.to_string())),
    }
}

/// Writes one grasp's frames as `root/<object>/<grasp>.avi` and its truth beside it.
pub fn grasp(root: &Path, object: &str, grasp: &str, frames: &[Frame]) -> Result<Row, EvalError> {
    let object = object_name(object);
    let folder = root.join(&object);
    std::fs::create_dir_all(&folder).map_err(|e| EvalError::File(folder.clone(), e.to_string()))?;
    let video = folder.join(format!("{grasp}.avi"));
    let fail = |why: String| EvalError::File(video.clone(), why);
    let size = format!("{FRAME_WIDTH}x{FRAME_HEIGHT}");
    let mut ffmpeg = Command::new("ffmpeg")
        .args(["-v", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", &size, "-r", "25", "-i", "-"])
        .args(["-c:v", "ffv1", "-y"])
        .arg(&video)
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| fail(format!("ffmpeg did not start ({e}): install ffmpeg to record grasps")))?;
    let mut stdin = ffmpeg.stdin.take().expect("piped");
    // A write fails when ffmpeg has stopped reading: it is reaped either way, and what it said
    // (a full disk, a path it cannot write) is the reason given.
    let written = frames.iter().try_for_each(|frame| stdin.write_all(&frame.rgb));
    drop(stdin);
    let out = ffmpeg.wait_with_output().map_err(|e| fail(e.to_string()))?;
    let said = String::from_utf8_lossy(&out.stderr).trim().to_string();
    match written {
        Err(e) if said.is_empty() => return Err(fail(format!("writing to ffmpeg: {e}"))),
        Err(_) => return Err(fail(format!("ffmpeg failed: {said}"))),
        Ok(()) if !out.status.success() => return Err(fail(format!("ffmpeg failed ({}): {said}", out.status))),
        Ok(()) => {}
    }
    let mut truth = String::from("frame,contact,slipping,slip_onset,stick_ratio,normal_n\n");
    for (k, f) in frames.iter().enumerate() {
        let t = f.truth.unwrap_or_default();
        let (c, s, o) = (t.contact as u8, t.slipping as u8, t.slip_onset as u8);
        truth += &format!("{k},{c},{s},{o},{:.4},{:.3}\n", t.stick_ratio, t.normal_n);
    }
    let truth_path = folder.join(format!("{grasp}.truth.csv"));
    std::fs::write(&truth_path, truth).map_err(|e| EvalError::File(truth_path, e.to_string()))?;
    Ok(Row {
        object: object.clone(),
        grasp: grasp.into(),
        label: label(frames),
        video: format!("{object}/{grasp}.avi"),
    })
}

/// Writes `root/grasps.csv`.
pub fn labels(root: &Path, rows: &[Row]) -> Result<(), EvalError> {
    let mut text = String::from("object,grasp,label,camera_0\n");
    for r in rows {
        text += &format!("{},{},{},{}\n", r.object, r.grasp, r.label, r.video);
    }
    let path = root.join("grasps.csv");
    std::fs::create_dir_all(root).map_err(|e| EvalError::File(root.into(), e.to_string()))?;
    std::fs::write(&path, text).map_err(|e| EvalError::File(path, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::Truth;
    use std::time::Instant;

    fn frame(seq: u64, contact: bool, slipping: bool) -> Frame {
        let truth = Truth { contact, slipping, ..Truth::default() };
        let rgb = vec![(seq * 40) as u8; (FRAME_WIDTH * FRAME_HEIGHT * 3) as usize];
        Frame { seq, captured: Instant::now(), width: FRAME_WIDTH, height: FRAME_HEIGHT, rgb, truth: Some(truth) }
    }

    #[test]
    fn a_grasp_is_slip_only_if_the_object_slid_while_in_contact() {
        assert_eq!(label(&[frame(0, false, false), frame(1, true, false)]), "stable");
        assert_eq!(label(&[frame(0, true, false), frame(1, true, true)]), "slip");
        assert_eq!(label(&[frame(0, false, true)]), "stable", "no slip without contact");
    }

    #[test]
    fn recorded_grasps_read_back_exactly_as_a_dataset() {
        let root = tempfile::tempdir().unwrap();
        let frames: Vec<Frame> = (0..4).map(|k| frame(k, k > 0, k == 3)).collect();
        let row = grasp(root.path(), "paper cup", "g001", &frames).unwrap();
        labels(root.path(), std::slice::from_ref(&row)).unwrap();
        let rows = crate::sensor::import::read_labels(&root.path().join("grasps.csv")).unwrap();
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!((r.object.as_str(), r.grasp.as_str(), r.label.as_str()), ("sim_paper_cup", "g001", "slip"));
        let mut video = crate::sensor::import::VideoFrames::open(&root.path().join(&r.videos[0].1)).unwrap();
        let back = video.read_frames(10).unwrap();
        assert_eq!(back.len(), 4);
        assert!(back.iter().zip(&frames).all(|(b, f)| b.rgb == f.rgb), "the frames come back exactly");
        let truth = std::fs::read_to_string(root.path().join("sim_paper_cup/g001.truth.csv")).unwrap();
        let slipping: Vec<&str> = truth.lines().skip(1).map(|l| l.split(',').nth(2).unwrap()).collect();
        assert_eq!(slipping, ["0", "0", "0", "1"], "the truth is kept per frame");
        let err = check_empty(root.path()).unwrap_err().to_string();
        assert!(err.contains("not empty"), "{err}");
        check_empty(&root.path().join("new")).unwrap();
    }

    #[test]
    fn a_video_ffmpeg_cannot_write_fails_with_ffmpeg_s_reason() {
        let root = tempfile::tempdir().unwrap();
        // A folder where the video should go: ffmpeg stops reading, the frames meet a closed pipe.
        std::fs::create_dir_all(root.path().join("sim_paper_cup/g001.avi/in-the-way")).unwrap();
        let frames: Vec<Frame> = (0..200).map(|k| frame(k, true, false)).collect();
        let err = grasp(root.path(), "paper cup", "g001", &frames).unwrap_err().to_string();
        assert!(err.contains("g001.avi") && err.contains("ffmpeg failed"), "{err}");
        assert!(err.to_lowercase().contains("directory"), "ffmpeg's own reason is kept: {err}");
    }
}
