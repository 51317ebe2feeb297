//! The one change made to tract's optimised plan at load, a correctness fix: tract 0.21's
//! optimised kernel for element-wise ops on operands of one shape (`OptBinUnicast`) indexes past
//! its 4-value scratch buffer on some graphs (`tract-linalg` 0.21.19, `frame/unicast.rs`: "range
//! end index 32 out of range for slice of length 4"). Our clip transformer's written-out layer
//! norm ([1,1,32] × [1,1,32]) panics there, and 0.23.10 has the same code. A test
//! (`tracts_unicast_kernel_still_fails_on_the_clip_models_layer_norm`) fails once a tract upgrade
//! fixes it, and this file can then go; `docs/architecture.md` has it as an upstream candidate.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::ops::binary::{OptBinUnicast, TypedBinOp};

/// Every `OptBinUnicast` node runs tract's generic element-wise op instead: the same arithmetic
/// (a test compares the logits with the unoptimised plan's), a little slower on these small
/// tensors.
pub(super) fn without_unicast_kernels(mut model: TypedModel) -> TypedModel {
    for node in model.nodes_mut() {
        if let Some(unicast) = node.op_as::<OptBinUnicast>() {
            node.op = Box::new(TypedBinOp(unicast.binop.clone(), None));
        }
    }
    model
}
