"""Counts the multiply-add arithmetic of an ONNX model's Conv, ConvTranspose, MatMul and Gemm
nodes at batch 1 (2 FLOP per multiply-add), from ONNX's shape inference, for docs/onnx.md.

  python scripts/onnx_flops.py model.onnx [--by-prefix]
"""
import argparse, collections, json

import onnx
from onnx import shape_inference

ap = argparse.ArgumentParser()
ap.add_argument('model')
a = ap.parse_args()
m = onnx.load(a.model)
for i in m.graph.input:
    d = i.type.tensor_type.shape.dim[0]
    d.Clear()
    d.dim_value = 1
m = shape_inference.infer_shapes(m, data_prop=True)
shapes = {}
for v in list(m.graph.value_info) + list(m.graph.input) + list(m.graph.output):
    shapes[v.name] = [d.dim_value for d in v.type.tensor_type.shape.dim]
for t in m.graph.initializer:
    shapes[t.name] = list(t.dims)
total, by = 0, collections.Counter()
for n in m.graph.node:
    out = shapes.get(n.output[0])
    if n.op_type in ('Conv', 'ConvTranspose') and out:
        w = shapes[n.input[1]]
        macs = 1
        for d in out:
            macs *= d
        macs *= w[1] * w[2] * w[3]
    elif n.op_type in ('MatMul', 'Gemm') and out:
        a_shape, b_shape = shapes.get(n.input[0]), shapes.get(n.input[1])
        k = a_shape[-1] if a_shape else b_shape[-2]
        macs = k
        for d in out:
            macs *= d
    else:
        continue
    total += 2 * macs
    by[n.name.split(':')[-1].split('.')[0]] += 2 * macs
print(json.dumps(dict(model=a.model, gflop=round(total / 1e9, 1), parts={k: round(v / 1e9, 1) for k, v in by.items()})))
