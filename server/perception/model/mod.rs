//! The learned detectors, ONNX files run through tract: each is loaded, optimised and tried once
//! at start-up (so a wrong file fails then, naming itself, not at the first grasp), then run frame
//! by frame on the rating thread.
//!
//! | detector | file | input | state between frames |
//! |---|---|---|---|
//! | [`LearnedTouch`] `touch-cnn` | `touch.onnx` | `image` [1,3,48,64]: 5×5 block means (and, if the file has it, `reference`: the same of the untouched gel) | the reference |
//! | [`LearnedSlip`] `slip-gru` | `slip.onnx` | `features` [1,1,12], `state` [1,1,W] (W as the file declares) | the GRU's hidden state |
//! | [`WindowSlip`] `slip-timesformer` | `slip_timesformer.onnx` + `.json` | `clip` [1,T,3,H,W]: block means minus the reference's | a ring of past frames |
//!
//! Each outputs one `logit` [1,1]; the probability is its logistic sigmoid. [`FusedSlip`]
//! `slip-fused` runs both slip models on every frame and rates it with the mean of their
//! probabilities.
//!
//! Every detector refills input tensors allocated at load (shared with tract by `Arc`, not
//! copied; the GRU copies its next state into its own), and the clip model keeps its past frames
//! in a ring allocated at load: our per-frame code allocates nothing (tested below). tract itself
//! allocates every node's output on every run, and some nodes more: that we cannot remove
//! without changing tract; the clip model's export keeps its graph small
//! (`models/train/small_matmuls.py`), and the counts per frame are in `models/MODEL_CARD.md`.

mod rewrite;
mod slip_fused;
mod slip_gru;
mod slip_window;
mod touch_cnn;

pub use slip_fused::FusedSlip;
pub use slip_gru::{motion_says_slip, LearnedSlip, NEARLY_SURE as GRU_NEARLY_SURE, SURE as GRU_SURE};
pub use slip_window::{WindowSlip, WindowSpec};
pub use touch_cnn::{LearnedTouch, TOUCH_BLOCK};

use std::path::Path;
use std::sync::Arc;
use tract_onnx::prelude::*;

type Plan = Arc<TypedRunnableModel<TypedModel>>;

/// A model file that cannot be used: which file, and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[error("cannot load the model {path}: {why}")]
pub struct ModelError {
    pub path: String,
    pub why: String,
}

impl ModelError {
    pub(crate) fn new(path: &Path, why: impl std::fmt::Display) -> ModelError {
        ModelError { path: path.display().to_string(), why: why.to_string() }
    }
}

/// The inputs a model file may declare: (name, f32 shape) in order.
type Signature<'a> = &'a [(&'a str, &'a [usize])];

/// Reads the ONNX file `path` as it is, before [`load_parsed`] fixes and optimises it: what it
/// declares (an input's shape) can be read from it first.
fn parse(path: &Path) -> Result<InferenceModel, ModelError> {
    if !path.exists() {
        return Err(ModelError::new(path, "no such file"));
    }
    tract_onnx::onnx().model_for_path(path).map_err(|e| ModelError::new(path, format!("{e:#}")))
}

/// The shape that input `k` of `model` declares, where each of its dimensions is a number.
fn declared_shape(model: &InferenceModel, k: usize) -> Option<Vec<usize>> {
    model.input_fact(k).ok()?.shape.as_concrete_finite().ok().flatten().map(|s| s.to_vec())
}

/// Loads the ONNX file `path`, checks that its inputs are one of `signatures` (by name, in
/// order), fixes their shapes, optimises it and tries it once with `check(plan, signature)`.
/// Returns the plan and which signature the file has.
fn load_plan(
    path: &Path,
    signatures: &[Signature],
    check: impl Fn(&Plan, usize) -> TractResult<()>,
) -> Result<(Plan, usize), ModelError> {
    load_parsed(parse(path)?, path, signatures, check)
}

/// [`load_plan`] of a file already [`parse`]d.
fn load_parsed(
    mut model: InferenceModel,
    path: &Path,
    signatures: &[Signature],
    check: impl Fn(&Plan, usize) -> TractResult<()>,
) -> Result<(Plan, usize), ModelError> {
    let err = |e: TractError| ModelError::new(path, format!("{e:#}"));
    let names: Vec<String> =
        model.input_outlets().map_err(err)?.iter().map(|o| model.node(o.node).name.clone()).collect();
    let Some(which) = signatures.iter().position(|s| s.iter().map(|(n, _)| *n).eq(names.iter().map(String::as_str)))
    else {
        let expected: Vec<String> =
            signatures.iter().map(|s| format!("{:?}", s.iter().map(|(n, _)| *n).collect::<Vec<_>>())).collect();
        return Err(ModelError::new(path, format!("its inputs are {names:?}; expected {}", expected.join(" or "))));
    };
    for (k, (name, shape)) in signatures[which].iter().enumerate() {
        if let Some(declared) = declared_shape(&model, k).filter(|d| d != shape) {
            return Err(ModelError::new(
                path,
                format!("its input `{name}` is declared as {declared:?}; this detector feeds it {shape:?}"),
            ));
        }
        model = model.with_input_fact(k, f32::fact(shape.iter().copied()).into()).map_err(err)?;
    }
    let optimised = model.into_optimized().map_err(err)?;
    let plan = Arc::new(rewrite::without_unicast_kernels(optimised).into_runnable().map_err(err)?);
    check(&plan, which).map_err(err)?;
    Ok((plan, which))
}

/// Runs `plan`, a panic inside tract becoming an error: a model must not take the control thread
/// down with it. Afterwards the upper halves of the AVX registers are cleared again (see
/// [`clear_upper_avx_state`]).
fn run(plan: &Plan, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| plan.run(inputs)));
    clear_upper_avx_state();
    result.unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("no message");
        Err(TractError::msg(format!("tract panicked: {why}")))
    })
}

/// tract-linalg 0.21's x86-64 assembly kernels (matrix products, sigmoid, tanh) return with the
/// upper halves of the AVX registers still set: they never issue `vzeroupper`. Until something
/// clears them, every call from this thread's ordinary (SSE-encoded) code into glibc's AVX maths
/// routines pays a register-state penalty on each call, which makes `expf` and its kin many
/// times slower (the model card has the measurement). It is cleared so that no later code on
/// the control thread pays for tract's kernels. `vzeroupper` costs a few cycles.
fn clear_upper_avx_state() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU has AVX (checked just above), and between two statements no value of
        // ours lives in the registers' upper halves, which are all vzeroupper changes.
        unsafe { zero_upper() }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn zero_upper() {
    std::arch::x86_64::_mm256_zeroupper();
}

/// Runs `plan` on `inputs` and returns its one logit. The inputs are shared with tract for the
/// run, not copied: after it, the caller's `Arc`s are unique again and refilled in place.
fn run_logit(plan: &Plan, inputs: &[&Arc<Tensor>]) -> TractResult<f32> {
    let out = run(plan, inputs.iter().map(|t| TValue::Const(Arc::clone(t))).collect())?;
    logit_of(&out)
}

/// The first output of a run, which must be the `logit` [1,1].
fn logit_of(out: &[TValue]) -> TractResult<f32> {
    let logit = out.first().ok_or_else(|| TractError::msg("the model has no output"))?;
    if logit.shape() != [1, 1] {
        return Err(TractError::msg(format!("logit has shape {:?}; expected [1, 1]", logit.shape())));
    }
    Ok(logit.as_slice::<f32>()?[0])
}

#[cfg(test)]
mod tests {
    use super::rewrite::without_unicast_kernels;
    use super::*;
    use crate::alloc_count::allocations;
    use crate::perception::{Percept, Perception, SlipDetector, TouchDetector};
    use crate::sensor::Frame;
    use crate::sim::physics::ContactState;
    use tract_onnx::tract_core::ops::binary::OptBinUnicast;

    fn model(name: &str) -> std::path::PathBuf {
        crate::eval::default_models_dir().join(name)
    }

    /// A grasp: untouched gel, pressed harder, then sliding.
    fn grasp() -> Vec<Frame> {
        let mut states = vec![ContactState::default(); 2];
        states.extend((0..6).map(|i| ContactState {
            normal_n: 0.5 + i as f64,
            stick_ratio: 1.0,
            ..Default::default()
        }));
        states.extend((0..8).map(|i| ContactState {
            normal_n: 4.0,
            shear_n: 1.9,
            slipping: true,
            slip_disp_m: i as f64 * 0.0004,
            ..Default::default()
        }));
        crate::sim::gel::rendered_frames(3, &states)
    }

    /// tract's own heap allocations for one run of `plan` on `inputs`.
    fn tract_run(plan: &Plan, inputs: &[&Arc<Tensor>]) -> usize {
        allocations(|| run(plan, inputs.iter().map(|t| TValue::Const(Arc::clone(t))).collect()).unwrap()).1
    }

    #[test]
    fn the_learned_detectors_allocate_nothing_beyond_their_tract_run() {
        let f = grasp();
        let mut touch = LearnedTouch::load(&model("touch.onnx")).unwrap();
        let mut gru = LearnedSlip::load(&model("slip.onnx")).unwrap();
        let mut clip = WindowSlip::load(&model("slip_timesformer.onnx")).unwrap();
        touch.set_reference(&f[0]);
        for (i, frame) in f.iter().enumerate() {
            let (_, t) = allocations(|| touch.touch_probability(frame));
            let (_, g) = allocations(|| gru.slip_probability(frame));
            let (_, c) = allocations(|| clip.slip_probability(frame));
            if i < 2 {
                continue; // the first runs size tract's thread-local scratch space
            }
            let inputs = touch.inputs();
            assert_eq!(t, tract_run(&touch.plan, &inputs), "touch, frame {i}");
            assert_eq!(g, tract_run(&gru.plan, &[&gru.input, &gru.state]), "GRU, frame {i}");
            assert_eq!(c, tract_run(&clip.plan, &[&clip.input]), "clip model, frame {i}");
        }
    }

    /// Rates `frames` with every learned model (touch CNN, fused GRU and clip model) on a new
    /// thread, as the rating thread does: loaded on this one, warmed up on that one, no reset
    /// until `reset_at`.
    fn rate_on_a_new_thread(frames: Vec<Frame>, reset_at: usize) -> Vec<Percept> {
        let touch = LearnedTouch::load(&model("touch.onnx")).unwrap();
        let gru = LearnedSlip::load(&model("slip.onnx")).unwrap();
        let clip = WindowSlip::load(&model("slip_timesformer.onnx")).unwrap();
        let mut perception = Perception::new(Box::new(touch), Box::new(FusedSlip::new(gru, clip)));
        std::thread::spawn(move || {
            perception.warm_up();
            let mut out = Vec::with_capacity(frames.len());
            for (i, frame) in frames.iter().enumerate() {
                if i == reset_at {
                    perception.reset(&frames[0]); // Start, as on the rating thread
                }
                out.push(perception.process(frame, 0.5, 0.5));
            }
            out
        })
        .join()
        .unwrap()
    }

    #[test]
    fn every_learned_model_rates_a_grasp_on_a_thread_of_its_own() {
        // Idle frames first (the touch model has no reference yet), then a grasp's Start.
        let mut frames = grasp();
        frames.splice(0..0, grasp().into_iter().take(3));
        let rated = rate_on_a_new_thread(frames, 3);
        // The models did rate the grasp: it pressed, and the slip rating moved with the frames.
        assert!(rated.iter().any(|p| p.in_contact), "the touch model never saw the press");
        assert!(rated[4..].iter().any(|p| p.slip != rated[4].slip), "the slip rating never changed");
    }

    /// The one correctness fix among the rewrites: tract 0.21's `OptBinUnicast` kernel still
    /// panics on the clip model's written-out layer norm. When a tract upgrade fixes it, this
    /// fails, and `without_unicast_kernels` (and this test) can go.
    #[test]
    fn tracts_unicast_kernel_still_fails_on_the_clip_models_layer_norm() {
        let path = model("slip_timesformer.onnx");
        let clip = WindowSlip::load(&path).unwrap();
        let shape = [1, clip.spec().frames, 3, 48, 64];
        let mut m = tract_onnx::onnx().model_for_path(&path).unwrap();
        m = m.with_input_fact(0, f32::fact(shape).into()).unwrap();
        let optimised = m.into_optimized().unwrap();
        let unicast = optimised.nodes().iter().filter(|n| n.op_is::<OptBinUnicast>()).count();
        assert!(unicast > 0, "tract no longer plans OptBinUnicast here: without_unicast_kernels patches nothing");
        let plain: Plan = Arc::new(optimised.into_runnable().unwrap());
        let failed = run_logit(&plain, &[&clip.input]).expect_err(
            "tract now runs its unicast kernel on the clip model: without_unicast_kernels can go \
             (docs/architecture.md, upstream candidates)",
        );
        assert!(format!("{failed:#}").contains("panic"), "{failed:#}");
        let fixed: Plan = Arc::new(without_unicast_kernels(plain.model().clone()).into_runnable().unwrap());
        assert!(run_logit(&fixed, &[&clip.input]).unwrap().is_finite());
    }

    #[test]
    fn the_fixed_clip_plan_computes_what_tracts_unoptimised_plan_computes() {
        let path = model("slip_timesformer.onnx");
        let mut clip = WindowSlip::load(&path).unwrap();
        let shape = [1, clip.spec().frames, 3, 48, 64];
        let mut m = tract_onnx::onnx().model_for_path(&path).unwrap();
        m = m.with_input_fact(0, f32::fact(shape).into()).unwrap();
        // Typed and decluttered, not optimised: tract's reference ops, no unicast kernel.
        let reference: Plan = Arc::new(m.into_typed().unwrap().into_decluttered().unwrap().into_runnable().unwrap());
        for (i, frame) in grasp().iter().enumerate() {
            let ours = clip.logit(frame).unwrap();
            let theirs = run_logit(&reference, &[&clip.input]).unwrap();
            assert!((ours - theirs).abs() < 1e-4 * (1.0 + theirs.abs()), "frame {i}: {ours} against tract's {theirs}");
        }
    }
}
