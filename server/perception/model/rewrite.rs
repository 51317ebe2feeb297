//! Changes to tract's optimised plan made at load: the same arithmetic, run by code that works
//! on our graphs. Each rewrite names the tract 0.21 behaviour it avoids.

use std::borrow::Cow;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::binary::{OptBinUnicast, TypedBinOp};
use tract_onnx::tract_core::ops::nn::{Reduce, Reducer};

/// Every rewrite below, in order.
pub(super) fn rewrite(model: TypedModel) -> TypedModel {
    with_axis_reductions(without_unicast_kernels(model))
}

/// tract 0.21's optimised kernel for element-wise ops on operands of one shape (`OptBinUnicast`)
/// indexes past its 4-value scratch buffer on some graphs: our clip transformer's written-out
/// layer norm ([1,1,32] × [1,1,32]) panics there, and 0.23.10 has the same code. Every such node
/// runs tract's generic element-wise op instead: the same arithmetic (a test compares the logits
/// with the unoptimised plan's), a little slower on these small tensors.
pub(super) fn without_unicast_kernels(mut model: TypedModel) -> TypedModel {
    for node in model.nodes_mut() {
        if let Some(unicast) = node.op_as::<OptBinUnicast>() {
            node.op = Box::new(TypedBinOp(unicast.binop.clone(), None));
        }
    }
    model
}

/// tract 0.21 reduces with `Max`, and with `Sum` over any axis but the last, through a generic
/// path that builds an ndarray slice, and allocates its description, for every output value:
/// a softmax's ReduceMax allocates once per row, and those were the plan's most expensive nodes. (Which axis a reduction runs over
/// after optimisation is tract's choice: it moves axes to save transposes.) Every f32 `Max` or
/// `Sum` over one axis runs as [`AxisReduce`] instead: one allocation, its output, and a plain
/// loop.
fn with_axis_reductions(mut model: TypedModel) -> TypedModel {
    let f32_input: Vec<bool> = model
        .nodes()
        .iter()
        .map(|node| {
            let fact = node.inputs.first().and_then(|i| model.outlet_fact(*i).ok());
            fact.is_some_and(|f| f.datum_type == f32::datum_type())
        })
        .collect();
    for (node, f32_input) in model.nodes_mut().iter_mut().zip(f32_input) {
        let Some(reduce) = node.op_as::<Reduce>().filter(|r| f32_input && r.axes.len() == 1) else {
            continue;
        };
        let kind = match reduce.reducer {
            Reducer::Max => Reduction::Max,
            Reducer::Sum => Reduction::Sum,
            _ => continue,
        };
        node.op = Box::new(AxisReduce { axis: reduce.axes[0], kind });
    }
    model
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Reduction {
    /// The largest value; NaN values are ignored unless all are NaN.
    Max,
    Sum,
}

/// An f32 tensor reduced over one axis, kept with size 1 (as tract's `Reduce` keeps it).
#[derive(Clone, Debug)]
pub(super) struct AxisReduce {
    pub axis: usize,
    pub kind: Reduction,
}

impl Op for AxisReduce {
    fn name(&self) -> Cow<'_, str> {
        format!("AxisReduce<{:?}>", self.kind).into()
    }

    op_as_typed_op!();
}

impl EvalOp for AxisReduce {
    fn is_stateless(&self) -> bool {
        true
    }

    fn eval(&self, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let shape = input.shape();
        ensure!(self.axis < shape.len(), "AxisReduce over axis {} of shape {shape:?}", self.axis);
        let (n, inner): (usize, usize) = (shape[self.axis], shape[self.axis + 1..].iter().product());
        let mut out_shape: TVec<usize> = shape.into();
        out_shape[self.axis] = 1;
        let mut out = Tensor::zero::<f32>(&out_shape)?;
        let (x, y) = (input.as_slice::<f32>()?, out.as_slice_mut::<f32>()?);
        // Each kind has a loop of its own, so that its step inlines (through a function pointer
        // each value would be a call).
        match self.kind {
            Reduction::Max => reduce_into(x, y, (n, inner), f32::NAN, f32::max),
            Reduction::Sum => reduce_into(x, y, (n, inner), 0.0, |a, b| a + b),
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

/// `y` (outer×`inner`) ← `x` (outer×`n`×`inner`) folded over its middle axis from `start`,
/// the values in their order, as tract's reduction takes them.
fn reduce_into(x: &[f32], y: &mut [f32], (n, inner): (usize, usize), start: f32, step: impl Fn(f32, f32) -> f32) {
    y.fill(start);
    if n == 0 || inner == 0 {
        return;
    }
    if inner == 1 {
        // Over the last axis (a softmax's row, a layer norm's features): one row a value.
        for (acc, row) in y.iter_mut().zip(x.chunks_exact(n)) {
            *acc = row.iter().fold(*acc, |a, &v| step(a, v));
        }
        return;
    }
    for (acc, block) in y.chunks_exact_mut(inner).zip(x.chunks_exact(n * inner)) {
        for row in block.chunks_exact(inner) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a = step(*a, v);
            }
        }
    }
}

impl TypedOp for AxisReduce {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let input = inputs[0];
        ensure!(input.datum_type == f32::datum_type(), "AxisReduce takes an f32 tensor");
        ensure!(self.axis < input.rank(), "AxisReduce over axis {} of a rank {} tensor", self.axis, input.rank());
        let mut shape: TVec<TDim> = input.shape.to_tvec();
        shape[self.axis] = 1.to_dim();
        Ok(tvec!(f32::fact(shape)))
    }

    as_op!();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reduce(x: Tensor, axis: usize, kind: Reduction) -> Tensor {
        AxisReduce { axis, kind }.eval(tvec!(x.into_tvalue())).unwrap().remove(0).into_tensor()
    }

    #[test]
    fn each_axis_reduces_like_ndarray() {
        // 2×3×4, value 100a + 10b + c minus a little: every axis gives a different answer.
        let x = tract_ndarray::Array3::from_shape_fn((2, 3, 4), |(a, b, c)| (100 * a + 10 * b + c) as f32 - 0.5);
        for axis in 0..3 {
            let t = x.clone().into_tensor();
            let sum = reduce(t.clone(), axis, Reduction::Sum);
            let expected = x.sum_axis(tract_ndarray::Axis(axis)).insert_axis(tract_ndarray::Axis(axis));
            assert_eq!(sum, expected.into_tensor(), "sum over axis {axis}");
            let max = reduce(t, axis, Reduction::Max);
            let expected = x
                .map_axis(tract_ndarray::Axis(axis), |l| l.iter().copied().fold(f32::MIN, f32::max))
                .insert_axis(tract_ndarray::Axis(axis));
            assert_eq!(max, expected.into_tensor(), "max over axis {axis}");
        }
        let nan = tensor1(&[f32::NAN, 4.0, f32::NAN]);
        assert_eq!(reduce(nan, 0, Reduction::Max).as_slice::<f32>().unwrap(), [4.0]);
        let empty = Tensor::zero::<f32>(&[2, 0]).unwrap();
        assert_eq!(reduce(empty, 1, Reduction::Sum).as_slice::<f32>().unwrap(), [0.0, 0.0], "an empty sum is 0");
    }
}
