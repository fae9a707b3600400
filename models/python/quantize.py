#!/usr/bin/env python3
"""The quantiser of `hpsg model quantize`: static int8 quantisation of an HPSG model with
ONNX Runtime's own tool (`onnxruntime.quantization.quantize_static`).

  * calibration data: the model's real input batches, `[8, 4, P, P]` float32 written by
    the Rust pre-processing (one little-endian `NAME.f32` file per frame in --batches), so
    the ranges are measured on exactly what the cell feeds the network;
  * format QDQ (QuantizeLinear / DequantizeLinear pairs around each quantised operator,
    which ONNX Runtime fuses into integer kernels), weights int8 per output channel,
    activations uint8 (the x86 u8s8 kernels), min/max calibration; --reduce-range keeps
    weights in 7 bits for CPUs without VNNI, whose u8s8 multiply-add can saturate;
  * the float32 input and output and every `hpsg.*` contract entry are kept; only
    `hpsg.precision` becomes `int8` (the Rust loader checks it against the graph).

Prints a JSON summary (sizes, quantised operator counts) on stdout.
"""
import argparse
import json
import pathlib
import sys
import tempfile

import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process


class Batches(CalibrationDataReader):
    """Feeds the `*.f32` batches one by one, as ONNX Runtime's calibrator asks."""

    def __init__(self, files, name, shape):
        self.files = list(files)
        self.name = name
        self.shape = shape

    def get_next(self):
        if not self.files:
            return None
        f = self.files.pop(0)
        data = np.fromfile(f, dtype="<f4")
        if data.size != int(np.prod(self.shape)):
            raise SystemExit(f"{f}: {data.size} values, the contract's input {self.shape} needs {int(np.prod(self.shape))}")
        return {self.name: data.reshape(self.shape)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, type=pathlib.Path, help="fp32 model with the hpsg contract")
    ap.add_argument("--batches", required=True, type=pathlib.Path, help="folder of NAME.f32 input batches")
    ap.add_argument("--out", required=True, type=pathlib.Path, help="int8 model to write")
    ap.add_argument("--reduce-range", action="store_true", help="7-bit weights (CPUs without VNNI)")
    a = ap.parse_args()

    model = onnx.load(str(a.model))
    meta = {p.key: p.value for p in model.metadata_props}
    if meta.get("hpsg.precision", "fp32") != "fp32":
        sys.exit(f"{a.model}: hpsg.precision is {meta['hpsg.precision']}, only an fp32 model can be quantised")
    name = meta["hpsg.input.name"]
    shape = [int(x) for x in meta["hpsg.input.shape"].split(",")]
    files = sorted(a.batches.glob("*.f32"))
    if not files:
        sys.exit(f"{a.batches}: no *.f32 calibration batches")

    with tempfile.TemporaryDirectory() as tmp:
        pre = pathlib.Path(tmp) / "pre.onnx"
        raw = pathlib.Path(tmp) / "int8.onnx"
        # ONNX Runtime's recommended pre-pass: graph optimisation (Conv+BN fusion) and shape
        # inference, so that every activation gets a measured range. The symbolic pass needs
        # sympy and has nothing to add to a graph with fixed shapes.
        quant_pre_process(str(a.model), str(pre), skip_symbolic_shape=True)
        quantize_static(
            str(pre),
            str(raw),
            Batches(files, name, shape),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            reduce_range=a.reduce_range,
            calibrate_method=CalibrationMethod.MinMax,
        )
        q = onnx.load(str(raw))

    del q.metadata_props[:]
    for key, value in meta.items():
        if key != "hpsg.precision":
            q.metadata_props.add(key=key, value=value)
    q.metadata_props.add(key="hpsg.precision", value="int8")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(q, str(a.out))

    ops = {}
    for n in q.graph.node:
        ops[n.op_type] = ops.get(n.op_type, 0) + 1
    json.dump(
        {
            "out": str(a.out),
            "calibration_batches": len(files),
            "fp32_bytes": a.model.stat().st_size,
            "int8_bytes": a.out.stat().st_size,
            "reduce_range": a.reduce_range,
            "ops": ops,
            "onnx": onnx.__version__,
        },
        sys.stdout,
    )
    print()


if __name__ == "__main__":
    main()
