#!/usr/bin/env python3
"""Independent reference of the hpsg-models inference path, for the parity test.

Re-implements, from the conventions documented in models/src/rotation.rs,
preprocess.rs, postprocess.rs and select.rs (not from the Rust code's sampling maps),
the 8-rotation pre-processing, the post-processing and the action selection, with
numpy in float64, and runs the same ONNX model through the onnxruntime Python package.
Only numpy and onnxruntime are needed (the contract is read from ONNX Runtime's custom
metadata map, no `onnx` package).

Inputs (raw little-endian files in --heightmap-dir, S = hpsg.heightmap_size):
  color.u8      S*S*3 bytes, RGB
  height.f32    S*S float32, metres
  valid.u8      S*S bytes, 1 = valid depth
  workspace.u8  S*S bytes, 1 = inside the workspace mask
Outputs (in --out-dir):
  input.f32     [8,4,P,P] float32, the batch fed to ONNX Runtime
  q.f32         [8,S,S] float32, masked cells = -inf
  summary.json  contract numbers, argmax and the k candidates

Conventions, briefly (x = column, y = row, c = P/2, pad = (P-S)/2,
theta_i = i*180/R degrees, R(a) = [[cos a, -sin a], [sin a, cos a]]):
  pre:  rotated pixel q reads the zero-padded heightmap at p = c + R(theta_i)(q - c),
        bilinear, zero outside; colour (v/255 - mean)/std, height (v - mean)/std.
  post: cell (row, col) -> p = (col+pad, row+pad) -> q = c + R(-theta_i)(p - c)
        -> u = (q + 0.5)/stride - 0.5 clamped to [0, L-1] -> bilinear on [L, L].
  mask: -inf where not valid or outside the workspace.
"""
import argparse
import json
import os
import sys

import numpy as np
import onnxruntime as ort


def contract_from_metadata(meta):
    def floats(key):
        return np.array([float(v) for v in meta[key].split(",")], dtype=np.float64)

    return {
        "rotations": int(meta["hpsg.rotations"]),
        "heightmap_size": int(meta["hpsg.heightmap_size"]),
        "padded_size": int(meta["hpsg.padded_size"]),
        "output_stride": int(meta["hpsg.output_stride"]),
        "color_mean": floats("hpsg.norm.color_mean"),
        "color_std": floats("hpsg.norm.color_std"),
        "height_mean": float(meta["hpsg.norm.height_mean"]),
        "height_std": float(meta["hpsg.norm.height_std"]),
        "input_name": meta["hpsg.input.name"],
        "output_name": meta["hpsg.output.name"],
    }


def cos_sin(i, rotations):
    theta = np.deg2rad(i * 180.0 / rotations)
    c, s = np.cos(theta), np.sin(theta)
    # Quarter turns exact, as documented.
    c = float(np.round(c)) if abs(c - np.round(c)) < 1e-12 else float(c)
    s = float(np.round(s)) if abs(s - np.round(s)) < 1e-12 else float(s)
    return c, s


def bilinear_zero(img, x, y):
    """img [H, W, C]; samples at float coords (x = col, y = row), zero outside."""
    h, w, ch = img.shape
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    out = np.zeros(x.shape + (ch,), dtype=np.float64)
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = x0 + dx, y0 + dy
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        vals = np.zeros(x.shape + (ch,), dtype=np.float64)
        vals[inside] = img[yi[inside], xi[inside]]
        out += wgt[..., None] * vals
    return out


def bilinear_clamped(img, u, v):
    """img [L, L]; samples at float coords clamped to the edge (repeat)."""
    n = img.shape[0]
    u, v = np.clip(u, 0, n - 1), np.clip(v, 0, n - 1)
    x0 = np.minimum(np.floor(u).astype(np.int64), n - 2)
    y0 = np.minimum(np.floor(v).astype(np.int64), n - 2)
    fx, fy = u - x0, v - y0
    return ((1 - fx) * (1 - fy) * img[y0, x0] + fx * (1 - fy) * img[y0, x0 + 1]
            + (1 - fx) * fy * img[y0 + 1, x0] + fx * fy * img[y0 + 1, x0 + 1])


def preprocess(c, color, height, valid):
    s, p, r = c["heightmap_size"], c["padded_size"], c["rotations"]
    centre, pad = p // 2, (p - s) // 2
    raw = np.zeros((s, s, 4), dtype=np.float64)
    raw[..., :3] = color
    raw[..., 3] = np.where(valid & np.isfinite(height), np.maximum(height, 0.0), 0.0)
    qy, qx = np.mgrid[0:p, 0:p].astype(np.float64)
    scale = np.concatenate([1.0 / (255.0 * c["color_std"]), [1.0 / c["height_std"]]])
    mean = np.concatenate([c["color_mean"] / c["color_std"], [c["height_mean"] / c["height_std"]]])
    batch = np.zeros((r, 4, p, p), dtype=np.float64)
    for i in range(r):
        cs, sn = cos_sin(i, r)
        px = centre + cs * (qx - centre) - sn * (qy - centre)
        py = centre + sn * (qx - centre) + cs * (qy - centre)
        vals = bilinear_zero(raw, px - pad, py - pad)
        batch[i] = (vals * scale - mean).transpose(2, 0, 1)
    return batch


def postprocess(c, out, valid, workspace):
    s, p, r, st = c["heightmap_size"], c["padded_size"], c["rotations"], c["output_stride"]
    centre, pad = p // 2, (p - s) // 2
    rows, cols = np.mgrid[0:s, 0:s].astype(np.float64)
    px, py = cols + pad, rows + pad
    q = np.zeros((r, s, s), dtype=np.float64)
    for i in range(r):
        cs, sn = cos_sin(i, r)
        qx = centre + cs * (px - centre) + sn * (py - centre)
        qy = centre - sn * (px - centre) + cs * (py - centre)
        u = (qx + 0.5) / st - 0.5
        v = (qy + 0.5) / st - 0.5
        q[i] = bilinear_clamped(out[i, 0].astype(np.float64), u, v)
    q[:, ~(valid & workspace)] = -np.inf
    return q


def candidates(q, k, min_cells=10, min_yaw_deg=45.0):
    """Brute force: argmax, then the best action distinct from all chosen so far."""
    r, s, _ = q.shape
    rot, row, col = np.meshgrid(np.arange(r), np.arange(s), np.arange(s), indexing="ij")
    chosen = []
    allowed = np.isfinite(q)
    for _ in range(k):
        cand = np.where(allowed, q, -np.inf)
        flat = int(np.argmax(cand))  # lowest flat index among ties
        if not np.isfinite(cand.flat[flat]):
            break
        a = np.unravel_index(flat, q.shape)
        chosen.append({"rotation": int(a[0]), "row": int(a[1]), "col": int(a[2]), "q": float(q[a])})
        d = np.abs(rot - a[0]) % r
        yaw = np.minimum(d, r - d) * 180.0 / r
        distinct = (np.abs(row - a[1]) >= min_cells) | (np.abs(col - a[2]) >= min_cells) | (yaw >= min_yaw_deg - 1e-9)
        allowed &= distinct
    return chosen


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--heightmap-dir", required=True)
    ap.add_argument("--out-dir", required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--candidates", type=int, default=4)
    args = ap.parse_args()

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.intra_op_num_threads = args.threads
    sess = ort.InferenceSession(args.model, so, providers=["CPUExecutionProvider"])
    c = contract_from_metadata(sess.get_modelmeta().custom_metadata_map)
    s = c["heightmap_size"]

    d = args.heightmap_dir
    color = np.fromfile(os.path.join(d, "color.u8"), dtype=np.uint8).reshape(s, s, 3).astype(np.float64)
    height = np.fromfile(os.path.join(d, "height.f32"), dtype="<f4").reshape(s, s).astype(np.float64)
    valid = np.fromfile(os.path.join(d, "valid.u8"), dtype=np.uint8).reshape(s, s) != 0
    workspace = np.fromfile(os.path.join(d, "workspace.u8"), dtype=np.uint8).reshape(s, s) != 0

    batch = preprocess(c, color, height, valid).astype(np.float32)
    (out,) = sess.run([c["output_name"]], {c["input_name"]: batch})
    q = postprocess(c, out, valid, workspace)

    os.makedirs(args.out_dir, exist_ok=True)
    batch.astype("<f4").tofile(os.path.join(args.out_dir, "input.f32"))
    q.astype("<f4").tofile(os.path.join(args.out_dir, "q.f32"))
    summary = {
        "onnxruntime": ort.__version__,
        "numpy": np.__version__,
        "output_shape": list(out.shape),
        "contract": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in c.items()},
        "candidates": candidates(q, args.candidates),
    }
    with open(os.path.join(args.out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
