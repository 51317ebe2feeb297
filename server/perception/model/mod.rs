//! The learned detectors, ONNX files run through tract: each is loaded, optimised and tried once
//! at start-up (so a wrong file fails then, naming itself, not at the first grasp), then run frame
//! by frame on the control thread.
//!
//! | detector | file | input | state between frames |
//! |---|---|---|---|
//! | [`LearnedTouch`] `touch-cnn` | `touch.onnx` | `image` [1,3,48,64]: 5×5 block means (and, if the file has it, `reference`: the same of the untouched gel) | the reference |
//! | [`LearnedSlip`] `slip-gru` | `slip.onnx` | `features` [1,1,12], `state` [1,1,16] | the GRU's hidden state |
//! | [`WindowSlip`] `slip-timesformer` | `slip_timesformer.onnx` + `.json` | `clip` [1,T,3,H,W]: block means minus the reference's | a ring of past frames |
//!
//! Each outputs one `logit` [1,1]; the probability is its logistic sigmoid. [`FusedSlip`]
//! `slip-fused` runs both slip models on every frame and rates it with the mean of their
//! probabilities.
//!
//! The touch and clip detectors refill input tensors allocated at load (shared with tract by `Arc`,
//! not copied) and keep the clip's past frames in a ring allocated at load; the GRU builds its two
//! tiny inputs per frame. tract itself allocates its intermediate tensors on every run (a plan
//! keeps no state between calls), which we do not control.

mod slip_fused;
mod slip_gru;
mod slip_window;
mod touch_cnn;

pub use slip_fused::FusedSlip;
pub use slip_gru::{LearnedSlip, HIDDEN};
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

/// Loads the ONNX file `path`, checks that its inputs are one of `signatures` (by name, in
/// order), fixes their shapes, optimises it and tries it once with `check(plan, signature)`.
/// Returns the plan and which signature the file has.
fn load_plan(
    path: &Path,
    signatures: &[Signature],
    check: impl Fn(&Plan, usize) -> TractResult<()>,
) -> Result<(Plan, usize), ModelError> {
    if !path.exists() {
        return Err(ModelError::new(path, "no such file"));
    }
    let err = |e: TractError| ModelError::new(path, format!("{e:#}"));
    let mut model = tract_onnx::onnx().model_for_path(path).map_err(err)?;
    let names: Vec<String> =
        model.input_outlets().map_err(err)?.iter().map(|o| model.node(o.node).name.clone()).collect();
    let Some(which) = signatures.iter().position(|s| s.iter().map(|(n, _)| *n).eq(names.iter().map(String::as_str)))
    else {
        let expected: Vec<String> =
            signatures.iter().map(|s| format!("{:?}", s.iter().map(|(n, _)| *n).collect::<Vec<_>>())).collect();
        return Err(ModelError::new(path, format!("its inputs are {names:?}; expected {}", expected.join(" or "))));
    };
    for (k, (_, shape)) in signatures[which].iter().enumerate() {
        model = model.with_input_fact(k, f32::fact(shape.iter().copied()).into()).map_err(err)?;
    }
    let optimised = model.into_optimized().map_err(err)?;
    let plan = Arc::new(without_unicast_kernels(optimised).into_runnable().map_err(err)?);
    check(&plan, which).map_err(err)?;
    Ok((plan, which))
}

/// tract 0.21's optimised kernel for element-wise ops on operands of one shape (`OptBinUnicast`)
/// indexes past its 4-value scratch buffer on some graphs: our clip transformer's written-out
/// layer norm ([1,1,32] × [1,1,32]) panics there, and 0.23.10 has the same code. Every such node
/// runs tract's generic element-wise op instead: the same arithmetic (the clip model's logits
/// agree with the unoptimised plan's to 1e-6), a few microseconds slower on these small tensors.
fn without_unicast_kernels(mut model: TypedModel) -> TypedModel {
    use tract_onnx::tract_core::ops::binary::{OptBinUnicast, TypedBinOp};
    for node in model.nodes_mut() {
        if let Some(unicast) = node.op_as::<OptBinUnicast>() {
            node.op = Box::new(TypedBinOp(unicast.binop.clone(), None));
        }
    }
    model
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
/// routines pays a register-state penalty on each call. Measured on this project's x86-64
/// machine: `expf` over 18 432 values took 3.7 ms instead of 0.08 ms, 45× slower. Our own
/// per-frame code measured no different with or without the clearing (the slip features' maths
/// runs between model runs); it is cleared so that no later code on the control thread pays for
/// tract's kernels. `vzeroupper` costs a few cycles.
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
