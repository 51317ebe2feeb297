"""Rewrites the small batched matrix products of an exported ONNX model as multiply-and-sum.

tract 0.21 packs each matrix of a batched MatMul apart, with its own heap allocations: the clip
transformer's time attention (one patch over the window's 4 frames: 96 products of 4x16 by 16x4,
48 patches x 2 heads, then 96 of 4x4 by 4x16) made most of its allocations per frame (the
model card has the counts). A batched MatMul whose output matrices have a side of at most MAX_SIDE becomes

    ReduceSum(Mul(Unsqueeze(A, -1), Unsqueeze(B, -3)), axis -2)

which computes the same products up to float rounding (the sums run in another order), with a
few allocations per node (the server reduces over any one axis with its own op,
server/perception/model/rewrite.rs). The weights are not touched.

  python models/train/small_matmuls.py MODEL.onnx [OUT.onnx]   (in place without OUT)
"""

import sys

import numpy as np
import onnx
from onnx import helper, numpy_helper, shape_inference

MAX_SIDE = 8
# Beyond this many values the multiply-and-sum intermediate costs more than the packing saves:
# `wide`'s time attention (192 products of 8x16 by 16x8, 196 608 values) ran slower so written
# than as MatMul (models/EXPERIMENTS.md).
MAX_PRODUCT = 1 << 17


def shapes(model):
    """Static shape of every tensor that shape inference can tell."""
    inferred = shape_inference.infer_shapes(model)
    out = {}
    for v in list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output):
        dims = v.type.tensor_type.shape.dim
        if all(d.HasField("dim_value") for d in dims):
            out[v.name] = [d.dim_value for d in dims]
    for init in model.graph.initializer:
        out[init.name] = list(init.dims)
    return out


def small(a, b, max_side):
    """Whether a MatMul of these input shapes is batched, with one side of its output matrices at
    most `max_side`, and its multiply-and-sum form stays small (at most MAX_PRODUCT values)."""
    if a is None or b is None or len(a) < 3 or len(b) < 3:
        return False
    batch = int(np.prod(np.broadcast_shapes(tuple(a[:-2]), tuple(b[:-2]))))
    return min(a[-2], b[-1]) <= max_side and batch * a[-2] * a[-1] * b[-1] <= MAX_PRODUCT


def unbatch_small_matmuls(model, max_side=MAX_SIDE):
    """`model` with each batched MatMul of small output matrices written as multiply-and-sum.
    Returns the model and how many nodes were rewritten."""
    known = shapes(model)
    nodes, rewritten = [], 0
    for node in model.graph.node:
        a, b = (known.get(i) for i in node.input[:2]) if node.op_type == "MatMul" else (None, None)
        if not small(a, b, max_side):
            nodes.append(node)
            continue
        name = node.name or node.output[0]

        def const(suffix, values):
            t = numpy_helper.from_array(np.asarray(values, np.int64), f"{name}/{suffix}")
            model.graph.initializer.append(t)
            return t.name

        a1, b1, prod = f"{name}/a", f"{name}/b", f"{name}/prod"
        nodes += [
            helper.make_node("Unsqueeze", [node.input[0], const("a_axes", [-1])], [a1], name=f"{name}/unsqueeze_a"),
            helper.make_node("Unsqueeze", [node.input[1], const("b_axes", [-3])], [b1], name=f"{name}/unsqueeze_b"),
            helper.make_node("Mul", [a1, b1], [prod], name=f"{name}/mul"),
            helper.make_node("ReduceSum", [prod, const("sum_axes", [-2])], list(node.output), keepdims=0,
                             name=f"{name}/sum"),
        ]
        rewritten += 1
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    onnx.checker.check_model(model)
    return model, rewritten


def main():
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    src = sys.argv[1]
    dst = sys.argv[2] if len(sys.argv) == 3 else src
    model, n = unbatch_small_matmuls(onnx.load(src))
    onnx.save(model, dst)
    print(f"{dst}: {n} small batched MatMul nodes written as multiply-and-sum")


if __name__ == "__main__":
    main()
