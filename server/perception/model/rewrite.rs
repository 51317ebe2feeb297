//! Changes to tract's optimised plan made at load: the same arithmetic, run by code that works
//! on our graphs. Each rewrite names the tract 0.21 behaviour it avoids.

use std::borrow::Cow;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::array::{Gather, Slice};
use tract_onnx::tract_core::ops::binary::{OptBinByScalar, OptBinUnicast, TypedBinOp};
use tract_onnx::tract_core::ops::nn::{Reduce, Reducer};

/// Every rewrite below, in order.
pub(super) fn rewrite(model: TypedModel) -> TypedModel {
    with_copied_ranges(with_broadcast_loops(with_axis_reductions(without_unicast_kernels(model))))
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
/// loop. `MeanOfSquares` over the last axis (a layer norm's variance) squares a copy of the
/// whole input and sums its rows with tract's vectorised kernel, boxing a new kernel for each
/// row: [`AxisReduce`] squares its input in place (unless it is shared) and sums the rows with
/// that same kernel, boxed once.
fn with_axis_reductions(mut model: TypedModel) -> TypedModel {
    // Each node's first input's rank, where it is f32.
    let f32_input: Vec<Option<usize>> = model
        .nodes()
        .iter()
        .map(|node| {
            let fact = node.inputs.first().and_then(|i| model.outlet_fact(*i).ok());
            fact.filter(|f| f.datum_type == f32::datum_type()).map(|f| f.rank())
        })
        .collect();
    for (node, f32_input) in model.nodes_mut().iter_mut().zip(f32_input) {
        let Some(rank) = f32_input else { continue };
        let Some(reduce) = node.op_as::<Reduce>().filter(|r| r.axes.len() == 1) else {
            continue;
        };
        let kind = match reduce.reducer {
            Reducer::Max => Reduction::Max,
            Reducer::Sum => Reduction::Sum,
            Reducer::MeanOfSquares if reduce.axes[0] + 1 == rank => Reduction::MeanOfSquaresOfRows,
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
    /// The mean of the squares over the last axis, summed as tract sums them.
    MeanOfSquaresOfRows,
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
        if self.kind == Reduction::MeanOfSquaresOfRows {
            ensure!(inner == 1, "MeanOfSquaresOfRows over axis {} of shape {shape:?}", self.axis);
            mean_of_squares_of_rows(input.into_tensor(), out.as_slice_mut::<f32>()?, n)?;
            return Ok(tvec!(out.into_tvalue()));
        }
        let (x, y) = (input.as_slice::<f32>()?, out.as_slice_mut::<f32>()?);
        // Each kind has a loop of its own, so that its step inlines (through a function pointer
        // each value would be a call).
        match self.kind {
            Reduction::Max => reduce_into(x, y, (n, inner), f32::NAN, f32::max),
            Reduction::Sum => reduce_into(x, y, (n, inner), 0.0, |a, b| a + b),
            Reduction::MeanOfSquaresOfRows => unreachable!("reduced above"),
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

/// `y` ← the mean of the squares of each row of `n` values of `x`, as tract 0.21 computes it:
/// the squares summed by its vectorised kernel, times the ratio of the lengths. The kernel's
/// sum depends on where a row lies against its vector alignment, so the squares are made where
/// tract makes them, in a tensor of `x`'s shape (here `x`'s own, unless it is shared).
fn mean_of_squares_of_rows(mut x: Tensor, y: &mut [f32], n: usize) -> TractResult<()> {
    let x = x.as_slice_mut::<f32>()?;
    if n == 0 {
        // tract's ratio of lengths is then 0 / 0.
        y.fill(f32::NAN);
        return Ok(());
    }
    let sum = (tract_onnx::tract_core::tract_linalg::ops().sum_f32)();
    let norm = y.len() as f32 / x.len() as f32;
    x.iter_mut().for_each(|v| *v *= *v);
    for (acc, row) in y.iter_mut().zip(x.chunks_exact(n)) {
        *acc = sum.run_with_params(row, ())? * norm;
    }
    Ok(())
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

/// tract 0.21 runs an element-wise op whose operands differ in shape (and, after
/// [`without_unicast_kernels`], every one) as its generic `TypedBinOp`, which walks the operands
/// through ndarray's broadcasting, value by value, and one by a value per row (`OptBinByScalar`:
/// a layer norm's centring and scaling) as a kernel call per row: on our clip transformer's
/// small tensors the largest share of its run after the matrix products
/// (`models/EXPERIMENTS.md`). Every f32 `Add`, `Sub` and `Mul` runs as [`Broadcast`] instead:
/// the same operation on the same pairs of values, in strided loops.
fn with_broadcast_loops(mut model: TypedModel) -> TypedModel {
    let f32_inputs: Vec<bool> = model
        .nodes()
        .iter()
        .map(|node| {
            node.inputs.len() == 2
                && node.inputs.iter().all(|i| model.outlet_fact(*i).is_ok_and(|f| f.datum_type == f32::datum_type()))
        })
        .collect();
    for (node, f32_inputs) in model.nodes_mut().iter_mut().zip(f32_inputs) {
        let binop = match (node.op_as::<TypedBinOp>(), node.op_as::<OptBinByScalar>()) {
            (Some(TypedBinOp(binop, None)), _) => binop,
            (Some(TypedBinOp(binop, Some(out_type))), _) if *out_type == f32::datum_type() => binop,
            (_, Some(by_scalar)) => &by_scalar.binop,
            _ => continue,
        };
        if !f32_inputs {
            continue;
        }
        let kind = match binop.name() {
            "Add" => Arithmetic::Add,
            "Sub" => Arithmetic::Sub,
            "Mul" => Arithmetic::Mul,
            _ => continue,
        };
        node.op = Box::new(Broadcast { kind });
    }
    model
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Arithmetic {
    Add,
    Sub,
    Mul,
}

/// Two f32 tensors combined value by value, broadcast against each other as numpy does.
#[derive(Clone, Debug)]
pub(super) struct Broadcast {
    pub kind: Arithmetic,
}

impl Op for Broadcast {
    fn name(&self) -> Cow<'_, str> {
        format!("Broadcast<{:?}>", self.kind).into()
    }

    op_as_typed_op!();
}

impl EvalOp for Broadcast {
    fn is_stateless(&self) -> bool {
        true
    }

    fn eval(&self, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let (a, b) = args_2!(inputs);
        let shape = tract_onnx::tract_core::broadcast::multi_broadcast(&[a.shape(), b.shape()])?;
        let walk = Walk::new(&shape, a.shape(), b.shape());
        // Into `a`'s own values where it has the result's shape (as tract's op does), so that
        // a frame allocates no more than before.
        let out = if a.shape() == &*shape {
            let mut a = a.into_tensor();
            let x = a.as_slice_mut::<f32>()?;
            let y = b.as_slice::<f32>()?;
            match self.kind {
                Arithmetic::Add => walk.in_place(x, y, |a, b| a + b),
                Arithmetic::Sub => walk.in_place(x, y, |a, b| a - b),
                Arithmetic::Mul => walk.in_place(x, y, |a, b| a * b),
            }
            a
        } else {
            let mut out = Tensor::zero::<f32>(&shape)?;
            let (x, y, z) = (a.as_slice::<f32>()?, b.as_slice::<f32>()?, out.as_slice_mut::<f32>()?);
            match self.kind {
                Arithmetic::Add => walk.out_of_place(x, y, z, |a, b| a + b),
                Arithmetic::Sub => walk.out_of_place(x, y, z, |a, b| a - b),
                Arithmetic::Mul => walk.out_of_place(x, y, z, |a, b| a * b),
            }
            out
        };
        Ok(tvec!(out.into_tvalue()))
    }
}

impl TypedOp for Broadcast {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(inputs.iter().all(|f| f.datum_type == f32::datum_type()), "Broadcast takes two f32 tensors");
        let shape = tract_onnx::tract_core::broadcast::multi_broadcast(&[&*inputs[0].shape, &*inputs[1].shape])?;
        Ok(tvec!(f32::fact(shape)))
    }

    as_op!();
}

/// How a broadcast visits its operands: the result's axes merged where both operands step
/// through them as through one, the last of them walked by a plain loop, the rest counted.
struct Walk {
    /// The merged axes' lengths, outermost first; each operand's step along each (0 where it
    /// is broadcast).
    lengths: TVec<usize>,
    steps: [TVec<usize>; 2],
}

impl Walk {
    fn new(shape: &[usize], a: &[usize], b: &[usize]) -> Walk {
        // An operand's step along each of the result's axes: its row-major stride, or 0 where
        // it has length 1 there or lacks the axis (numpy aligns shapes at their last axes).
        let steps_of = |own: &[usize]| -> TVec<usize> {
            let pad = shape.len() - own.len();
            let mut steps: TVec<usize> = tvec![0; shape.len()];
            let mut stride = 1;
            for k in (0..own.len()).rev() {
                if own[k] != 1 {
                    steps[pad + k] = stride;
                }
                stride *= own[k];
            }
            steps
        };
        let (sa, sb) = (steps_of(a), steps_of(b));
        let (mut lengths, mut steps): (TVec<usize>, [TVec<usize>; 2]) = (tvec![], [tvec![], tvec![]]);
        for k in 0..shape.len() {
            if shape[k] == 1 {
                continue;
            }
            // This axis joins the one outside it where both operands step over the outer one by
            // the whole of this one: the two are walked as one, at this one's steps.
            if let (Some(&ia), Some(&ib)) = (steps[0].last(), steps[1].last()) {
                if ia == sa[k] * shape[k] && ib == sb[k] * shape[k] {
                    *lengths.last_mut().expect("an axis before") *= shape[k];
                    (*steps[0].last_mut().expect("an axis before"), *steps[1].last_mut().expect("an axis before")) =
                        (sa[k], sb[k]);
                    continue;
                }
            }
            lengths.push(shape[k]);
            steps[0].push(sa[k]);
            steps[1].push(sb[k]);
        }
        Walk { lengths, steps }
    }

    /// Calls `f` with the offsets into a and b of each run along the innermost axis, and where
    /// the run's values go in the result.
    fn runs(&self, mut f: impl FnMut(usize, usize, usize)) {
        let rank = self.lengths.len();
        if self.lengths.contains(&0) {
            return;
        }
        if rank == 0 {
            return f(0, 0, 0);
        }
        let inner = self.lengths[rank - 1];
        let outer = &self.lengths[..rank - 1];
        let mut index: TVec<usize> = tvec![0; outer.len()];
        let (mut oa, mut ob, mut oz) = (0, 0, 0);
        loop {
            f(oa, ob, oz);
            oz += inner;
            // The next index among the outer axes, last fastest.
            let mut k = outer.len();
            loop {
                if k == 0 {
                    return;
                }
                k -= 1;
                index[k] += 1;
                oa += self.steps[0][k];
                ob += self.steps[1][k];
                if index[k] < outer[k] {
                    break;
                }
                oa -= self.steps[0][k] * outer[k];
                ob -= self.steps[1][k] * outer[k];
                index[k] = 0;
            }
        }
    }

    fn inner(&self) -> (usize, usize, usize) {
        let rank = self.lengths.len();
        if rank == 0 {
            return (1, 0, 0);
        }
        (self.lengths[rank - 1], self.steps[0][rank - 1], self.steps[1][rank - 1])
    }

    /// `z` ← f(a, b) value by value.
    fn out_of_place(&self, a: &[f32], b: &[f32], z: &mut [f32], f: impl Fn(f32, f32) -> f32) {
        let (n, ia, ib) = self.inner();
        self.runs(|oa, ob, oz| {
            let z = &mut z[oz..oz + n];
            match (ia, ib) {
                (1, 1) => z.iter_mut().zip(&a[oa..oa + n]).zip(&b[ob..ob + n]).for_each(|((z, &a), &b)| *z = f(a, b)),
                (1, 0) => z.iter_mut().zip(&a[oa..oa + n]).for_each(|(z, &a)| *z = f(a, b[ob])),
                (0, 1) => z.iter_mut().zip(&b[ob..ob + n]).for_each(|(z, &b)| *z = f(a[oa], b)),
                _ => z.iter_mut().enumerate().for_each(|(i, z)| *z = f(a[oa + i * ia], b[ob + i * ib])),
            }
        });
    }

    /// `a` ← f(a, b) value by value, `a` having the result's shape.
    fn in_place(&self, a: &mut [f32], b: &[f32], f: impl Fn(f32, f32) -> f32) {
        let (n, _, ib) = self.inner();
        self.runs(|_, ob, oz| {
            let a = &mut a[oz..oz + n];
            match ib {
                1 => a.iter_mut().zip(&b[ob..ob + n]).for_each(|(a, &b)| *a = f(*a, b)),
                0 => a.iter_mut().for_each(|a| *a = f(*a, b[ob])),
                _ => a.iter_mut().enumerate().for_each(|(i, a)| *a = f(*a, b[ob + i * ib])),
            }
        });
    }
}

/// tract 0.21 copies a `Slice` of a tensor through ndarray's strided assignment, and a `Gather`
/// at one index value by value, building each value's coordinates: our clip transformer's slices
/// of the attention's queries, keys and values, and its pick of the last frame's tokens. Where
/// the tensor is f32 (and a `Slice`'s bounds known at load), each runs as [`AxisRange`]: the same
/// values, copied a run at a time.
fn with_copied_ranges(mut model: TypedModel) -> TypedModel {
    let f32_data: Vec<bool> = model
        .nodes()
        .iter()
        .map(|node| {
            let fact = |k: usize| node.inputs.get(k).and_then(|i| model.outlet_fact(*i).ok());
            let data = fact(0).is_some_and(|f| f.datum_type == f32::datum_type());
            // A Gather's index: one value (rank 0) of i64.
            let index =
                node.op_is::<Slice>() || fact(1).is_some_and(|f| f.datum_type == i64::datum_type() && f.rank() == 0);
            data && index
        })
        .collect();
    for (node, f32_data) in model.nodes_mut().iter_mut().zip(f32_data) {
        if !f32_data {
            continue;
        }
        let range = if let Some(slice) = node.op_as::<Slice>() {
            match (slice.start.to_usize(), slice.end.to_usize()) {
                (Ok(start), Ok(end)) if start <= end => AxisRange { axis: slice.axis, at: At::Range(start, end) },
                _ => continue,
            }
        } else if let Some(gather) = node.op_as::<Gather>() {
            AxisRange { axis: gather.axis, at: At::Index }
        } else {
            continue;
        };
        node.op = Box::new(range);
    }
    model
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum At {
    /// The indices `start..end`, the axis kept (a `Slice`).
    Range(usize, usize),
    /// The index given as the second input, the axis dropped (a `Gather` at one index; a
    /// negative one counts from the end).
    Index,
}

/// Part of an f32 tensor along one axis.
#[derive(Clone, Debug)]
pub(super) struct AxisRange {
    pub axis: usize,
    pub at: At,
}

impl Op for AxisRange {
    fn name(&self) -> Cow<'_, str> {
        format!("AxisRange<{:?}>", self.at).into()
    }

    op_as_typed_op!();
}

impl EvalOp for AxisRange {
    fn is_stateless(&self) -> bool {
        true
    }

    fn eval(&self, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let shape = inputs[0].shape();
        ensure!(self.axis < shape.len(), "AxisRange on axis {} of shape {shape:?}", self.axis);
        let n = shape[self.axis];
        let (start, end) = match self.at {
            At::Range(start, end) => (start, end),
            At::Index => {
                let k = *inputs.get(1).context("a Gather's index")?.to_scalar::<i64>()?;
                let k = if k < 0 { k + n as i64 } else { k };
                ensure!((0..n as i64).contains(&k), "Gather at {k} of an axis of {n}");
                (k as usize, k as usize + 1)
            }
        };
        ensure!(start <= end && end <= n, "range {start}..{end} of an axis of {n}");
        let mut out_shape: TVec<usize> = shape.into();
        out_shape[self.axis] = end - start;
        let mut out = Tensor::zero::<f32>(&out_shape)?;
        let inner: usize = shape[self.axis + 1..].iter().product();
        let (x, y) = (inputs[0].as_slice::<f32>()?, out.as_slice_mut::<f32>()?);
        let run = (end - start) * inner;
        if run > 0 {
            for (o, dst) in y.chunks_exact_mut(run).enumerate() {
                dst.copy_from_slice(&x[(o * n + start) * inner..][..run]);
            }
        }
        if self.at == At::Index {
            out_shape.remove(self.axis);
            out = out.into_shape(&out_shape)?;
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

impl TypedOp for AxisRange {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let input = inputs[0];
        ensure!(input.datum_type == f32::datum_type(), "AxisRange takes an f32 tensor");
        ensure!(self.axis < input.rank(), "AxisRange on axis {} of a rank {} tensor", self.axis, input.rank());
        let mut shape: TVec<TDim> = input.shape.to_tvec();
        match self.at {
            At::Range(start, end) => shape[self.axis] = (end - start).to_dim(),
            At::Index => drop(shape.remove(self.axis)),
        }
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
        // The mean of squares over the last axis, against tract's own op to the bit.
        let rows =
            tract_ndarray::Array3::from_shape_fn((2, 3, 37), |(a, b, c)| ((a * 37 + b * 5 + c) as f32).sin() * 3.0);
        let tracts = Reduce::new(tvec![2], Reducer::MeanOfSquares).eval(tvec!(rows.clone().into_tvalue())).unwrap();
        assert_eq!(reduce(rows.into_tensor(), 2, Reduction::MeanOfSquaresOfRows), tracts[0].clone().into_tensor());
        let nan = tensor1(&[f32::NAN, 4.0, f32::NAN]);
        assert_eq!(reduce(nan, 0, Reduction::Max).as_slice::<f32>().unwrap(), [4.0]);
        let empty = Tensor::zero::<f32>(&[2, 0]).unwrap();
        assert_eq!(reduce(empty, 1, Reduction::Sum).as_slice::<f32>().unwrap(), [0.0, 0.0], "an empty sum is 0");
    }

    #[test]
    fn broadcasts_give_tracts_values_exactly() {
        use tract_onnx::tract_core::ops::binary::BinMiniOp;
        use tract_onnx::tract_core::ops::math::{Add, Mul, Sub};
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut tensor = |shape: &[usize]| {
            let n = shape.iter().product();
            let values: Vec<f32> = (0..n)
                .map(|_| {
                    seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                    (seed >> 40) as f32 / (1u64 << 24) as f32 * 8.0 - 4.0
                })
                .collect();
            tract_ndarray::ArrayD::from_shape_vec(shape, values).unwrap().into_tensor()
        };
        // The clip transformer's pairs, and the other ways shapes broadcast: a missing axis, a
        // scalar, both operands broadcast along one axis, a result with axes of length 1, an
        // empty result.
        let pairs: &[(&[usize], &[usize])] = &[
            (&[48, 1, 4, 2, 16], &[48, 4, 4, 2, 1]),
            (&[48, 4, 1, 2, 16], &[48, 1, 4, 2, 16]),
            (&[48, 4, 4, 2, 1], &[48, 4, 1, 2, 1]),
            (&[4, 48, 32], &[1, 1, 32]),
            (&[4, 48, 32], &[4, 1, 32]),
            (&[4, 2, 48, 48], &[4, 2, 48, 48]),
            (&[1, 1, 32], &[4, 48, 32]),
            (&[3, 5], &[5]),
            (&[3, 1], &[1, 7]),
            (&[2, 1, 3], &[1, 4, 1]),
            (&[], &[6, 2]),
            (&[1, 1], &[1, 1]),
            (&[2, 3], &[]),
            (&[0, 3], &[1, 3]),
        ];
        let ops: [(Arithmetic, Box<dyn BinMiniOp>); 3] =
            [(Arithmetic::Add, Box::new(Add)), (Arithmetic::Sub, Box::new(Sub)), (Arithmetic::Mul, Box::new(Mul))];
        for &(sa, sb) in pairs {
            let (a, b) = (tensor(sa), tensor(sb));
            for (kind, binop) in &ops {
                let inputs = || tvec!(a.clone().into_tvalue(), b.clone().into_tvalue());
                // tract's op takes operands of one rank (its typed graphs add the axes).
                let rank = sa.len().max(sb.len());
                let padded = |t: &Tensor| {
                    let mut shape = vec![1; rank - t.rank()];
                    shape.extend_from_slice(t.shape());
                    t.clone().into_shape(&shape).unwrap().into_tvalue()
                };
                let tracts = TypedBinOp(binop.clone(), None).eval(tvec!(padded(&a), padded(&b))).unwrap().remove(0);
                let tracts = tracts.into_tensor();
                let ours = Broadcast { kind: *kind }.eval(inputs()).unwrap().remove(0).into_tensor();
                assert_eq!(ours, tracts, "{kind:?} of {sa:?} and {sb:?}");
            }
        }
    }

    #[test]
    fn ranges_and_picks_along_an_axis_give_tracts_values() {
        use tract_onnx::tract_core::plan::SessionState;
        let x =
            tract_ndarray::Array4::from_shape_fn((3, 4, 5, 2), |(a, b, c, d)| (1000 * a + 100 * b + 10 * c + d) as f32)
                .into_tensor();
        let session = SessionState::default();
        for axis in 0..4 {
            let n = x.shape()[axis];
            for (start, end) in [(0, n), (1, n), (0, 1), (n - 1, n), (1, 1)] {
                let tracts = Slice::new(axis, start, end).eval_with_session(&session, tvec!(x.clone().into_tvalue()));
                let ours = AxisRange { axis, at: At::Range(start, end) }.eval(tvec!(x.clone().into_tvalue()));
                assert_eq!(ours.unwrap()[0], tracts.unwrap()[0], "slice {start}..{end} of axis {axis}");
            }
            for k in [0, n as i64 - 1, -1, -(n as i64)] {
                let inputs = || tvec!(x.clone().into_tvalue(), tensor0(k).into_tvalue());
                let tracts = Gather::new(axis).eval(inputs()).unwrap();
                let ours = AxisRange { axis, at: At::Index }.eval(inputs()).unwrap();
                assert_eq!(ours[0], tracts[0], "pick {k} of axis {axis}");
            }
            let beyond =
                AxisRange { axis, at: At::Index }.eval(tvec!(x.clone().into_tvalue(), tensor0(n as i64).into_tvalue()));
            assert!(beyond.is_err(), "an index past the axis is an error, not a read past the tensor");
        }
    }
}
