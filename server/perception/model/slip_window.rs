//! The windowed slip detector: a video transformer (`models/slip_timesformer.onnx`) over a short
//! clip of past frames, oldest first, each as its block means minus the reference's (the first
//! frame after [`reset`](SlipDetector::reset)). The sidecar `slip_timesformer.json` says how many
//! frames (`frames`, T), how far apart (`stride`, in frames) and the block size (`block`, px).
//!
//! At frame t the clip holds frames t − (T−1−k)·stride for k = 0..T; a frame before the first
//! one is the reference itself, all zeros. Only frames already seen are used: a decision never
//! waits for, or reads, a later frame.

use super::{declared_shape, load_parsed, parse, run_logit, ModelError, Plan};
use crate::perception::preprocess::{block_grid, block_mean, PreprocessError};
use crate::perception::{sigmoid, SlipDetector};
use crate::sensor::{Frame, FRAME_HEIGHT, FRAME_WIDTH};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tract_onnx::prelude::*;

/// The clip the model was trained on, from the sidecar JSON.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
pub struct WindowSpec {
    /// Frames per clip, T.
    pub frames: usize,
    /// Frames between two clip frames.
    pub stride: usize,
    /// Side of the pixel blocks, px.
    pub block: usize,
}

impl WindowSpec {
    /// Reads and checks the sidecar at `path`.
    pub fn read(path: &Path) -> Result<WindowSpec, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ModelError::new(
                path,
                format!("{e}: the clip model needs this sidecar, e.g. {{\"frames\": 8, \"stride\": 3, \"block\": 5}}"),
            )
        })?;
        let spec: WindowSpec = serde_json::from_str(&text).map_err(|e| {
            ModelError::new(path, format!("not the sidecar JSON {{\"frames\", \"stride\", \"block\"}}: {e}"))
        })?;
        // Bounds that keep the ring buffer small; a trained clip is far shorter.
        if !(1..=64).contains(&spec.frames) || !(1..=64).contains(&spec.stride) {
            return Err(ModelError::new(
                path,
                format!("frames {} and stride {} must each be 1–64", spec.frames, spec.stride),
            ));
        }
        block_grid(FRAME_WIDTH, FRAME_HEIGHT, spec.block).map_err(|e| ModelError::new(path, e))?;
        Ok(spec)
    }

    /// How many past frames the clip reaches over, the current one included.
    pub fn depth(&self) -> usize {
        (self.frames - 1) * self.stride + 1
    }
}

/// The sidecar of a clip model: the same name with `.json`.
pub fn sidecar_path(model: &Path) -> PathBuf {
    model.with_extension("json")
}

/// The past frames a clip is cut from: each frame preprocessed once, on arrival, into a ring
/// allocated up front.
pub struct ClipWindow {
    spec: WindowSpec,
    /// Values of one preprocessed frame, 3·H·W.
    plane: usize,
    /// The reference's block means.
    reference: Vec<f32>,
    /// The last `spec.depth()` preprocessed frames; frame n sits in slot n mod depth.
    ring: Vec<f32>,
    /// Frames taken since the reset.
    seen: usize,
}

impl ClipWindow {
    /// An empty window for `width`×`height` frames.
    pub fn new(spec: WindowSpec, width: u32, height: u32) -> Result<ClipWindow, PreprocessError> {
        let (rows, cols) = block_grid(width, height, spec.block)?;
        let plane = 3 * rows * cols;
        Ok(ClipWindow { spec, plane, reference: vec![0.0; plane], ring: vec![0.0; spec.depth() * plane], seen: 0 })
    }

    /// Forgets every frame: the next one is the reference.
    pub fn reset(&mut self) {
        self.seen = 0;
    }

    /// Values of the whole clip, T·3·H·W.
    pub fn clip_len(&self) -> usize {
        self.spec.frames * self.plane
    }

    /// Takes the newest frame: its block means minus the reference's.
    pub fn push(&mut self, frame: &Frame) -> Result<(), PreprocessError> {
        let (block, depth, plane) = (self.spec.block, self.spec.depth(), self.plane);
        if self.seen == 0 {
            block_mean(frame, block, &mut self.reference)?;
        }
        let slot = &mut self.ring[(self.seen % depth) * plane..][..plane];
        block_mean(frame, block, slot)?;
        for (v, r) in slot.iter_mut().zip(&self.reference) {
            *v -= r;
        }
        self.seen += 1;
        Ok(())
    }

    /// Writes the clip ending at the newest frame into `out` (T·3·H·W, oldest first).
    pub fn fill(&self, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.clip_len(), "the clip buffer fits the window");
        let (depth, plane) = (self.spec.depth(), self.plane);
        let newest = self.seen.saturating_sub(1);
        for (k, dst) in out.chunks_exact_mut(plane).take(self.spec.frames).enumerate() {
            let back = (self.spec.frames - 1 - k) * self.spec.stride;
            match newest.checked_sub(back) {
                Some(n) if self.seen > 0 => dst.copy_from_slice(&self.ring[(n % depth) * plane..][..plane]),
                // Before the first frame: the reference itself.
                _ => dst.fill(0.0),
            }
        }
    }
}

pub struct WindowSlip {
    pub(super) plan: Plan,
    window: ClipWindow,
    /// The `clip` input, allocated at load and refilled in place every frame.
    pub(super) input: Arc<Tensor>,
}

impl WindowSlip {
    /// Loads `path` and its sidecar (input `clip` [1,T,3,H,W], output `logit` [1,1]), allocates
    /// the buffers and runs the model once on a still clip to check the output.
    pub fn load(path: &Path) -> Result<WindowSlip, ModelError> {
        let spec = WindowSpec::read(&sidecar_path(path))?;
        let (rows, cols) = block_grid(FRAME_WIDTH, FRAME_HEIGHT, spec.block).map_err(|e| ModelError::new(path, e))?;
        let shape = [1, spec.frames, 3, rows, cols];
        let model = parse(path)?;
        if let Some(declared) = declared_shape(&model, 0).filter(|d| d[..] != shape) {
            return Err(ModelError::new(
                path,
                format!(
                    "it declares its `clip` input as {declared:?}, but its sidecar {} (frames {}, block {}) gives \
                     {shape:?}: the two files come from different exports; copy both from the same training run",
                    sidecar_path(path).display(),
                    spec.frames,
                    spec.block
                ),
            ));
        }
        let input = Arc::new(Tensor::zero::<f32>(&shape).map_err(|e| ModelError::new(path, e))?);
        let check = |plan: &Plan, _| run_logit(plan, &[&input]).map(drop);
        let (plan, _) = load_parsed(model, path, &[&[("clip", &shape)]], check)?;
        let window = ClipWindow::new(spec, FRAME_WIDTH, FRAME_HEIGHT).map_err(|e| ModelError::new(path, e))?;
        Ok(WindowSlip { plan, window, input })
    }

    pub fn spec(&self) -> WindowSpec {
        self.window.spec
    }

    /// Takes `frame` into the window and returns the slip logit of the clip ending at it.
    pub fn logit(&mut self, frame: &Frame) -> TractResult<f32> {
        self.window.push(frame)?;
        // Unique again after every run, so this does not copy.
        self.window.fill(Arc::make_mut(&mut self.input).as_slice_mut::<f32>()?);
        run_logit(&self.plan, &[&self.input])
    }

    /// Takes `frame` into the window without rating it: the clips of later frames reach back to
    /// it all the same, and their ratings are those of a window that rated every frame.
    pub fn take(&mut self, frame: &Frame) {
        if let Err(e) = self.window.push(frame) {
            tracing::error!("clip slip model could not take a frame: {e:#}");
        }
    }
}

impl SlipDetector for WindowSlip {
    fn name(&self) -> &'static str {
        "slip-timesformer"
    }

    /// The next frame becomes the reference and the window starts empty.
    fn reset(&mut self) {
        self.window.reset();
    }

    fn warm_up(&mut self) {
        if let Err(e) = run_logit(&self.plan, &[&self.input]) {
            tracing::error!("clip slip model failed on its last clip: {e:#}");
        }
    }

    fn slip_probability(&mut self, frame: &Frame) -> f32 {
        match self.logit(frame) {
            Ok(logit) => sigmoid(logit),
            Err(e) => {
                tracing::error!("clip slip model failed on a frame: {e:#}");
                0.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    /// A 10×5 frame of one grey level.
    fn grey(level: u8) -> Frame {
        Frame { seq: 0, captured: Instant::now(), width: 10, height: 5, rgb: vec![level; 10 * 5 * 3], truth: None }
    }

    /// The first value of each clip frame, in grey levels.
    fn levels(w: &ClipWindow) -> Vec<f32> {
        let mut clip = vec![f32::NAN; w.clip_len()];
        w.fill(&mut clip);
        clip.chunks_exact(w.plane).map(|f| (f[0] * 255.0).round()).collect()
    }

    #[test]
    fn the_clip_is_strided_past_frames_minus_the_reference_oldest_first() {
        let spec = WindowSpec { frames: 3, stride: 2, block: 5 };
        let mut w = ClipWindow::new(spec, 10, 5).unwrap();
        assert_eq!(spec.depth(), 5);
        // Frame n is grey 10 + 3n, so minus the reference (frame 0) it is 3n.
        let mut seen = Vec::new();
        for n in 0..8u8 {
            w.push(&grey(10 + 3 * n)).unwrap();
            seen.push(levels(&w));
        }
        assert_eq!(seen[0], [0.0, 0.0, 0.0], "the reference itself, and zeros before it");
        assert_eq!(seen[1], [0.0, 0.0, 3.0]);
        assert_eq!(seen[3], [0.0, 3.0, 9.0], "frame 3: frames -1, 1, 3");
        assert_eq!(seen[4], [0.0, 6.0, 12.0], "frame 4: frames 0, 2, 4");
        assert_eq!(seen[7], [9.0, 15.0, 21.0], "frame 7: frames 3, 5, 7, the ring wrapped");
        w.reset();
        w.push(&grey(100)).unwrap();
        assert_eq!(levels(&w), [0.0, 0.0, 0.0], "after a reset the next frame is the reference");
    }

    #[test]
    fn a_bad_sidecar_is_named_with_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("slip_timesformer.json");
        std::fs::write(&path, r#"{"frames": 8, "stride": 3}"#).unwrap();
        let e = WindowSpec::read(&path).unwrap_err().to_string();
        assert!(e.contains("slip_timesformer.json") && e.contains("block"), "{e}");
        std::fs::write(&path, r#"{"frames": 8, "stride": 3, "block": 7}"#).unwrap();
        let e = WindowSpec::read(&path).unwrap_err().to_string();
        assert!(e.contains("7×7"), "{e}");
        let e = WindowSpec::read(&dir.path().join("absent.json")).unwrap_err().to_string();
        assert!(e.contains("absent.json") && e.contains("sidecar"), "{e}");
    }
}
