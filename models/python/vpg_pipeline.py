#!/usr/bin/env python3
"""The Python side of `hpsg bench compare`: a VPG-style perception pipeline, timed per stage.

What a researcher would write from the VPG code base (Zeng et al. 2018, `utils.py` and
`trainer.py`), with the same model, the same recorded frames and the same thread count as
the Rust loop:

  heightmap    numpy: back-project every pixel, transform into the base frame, sort by z,
               bin into the workspace grid (the highest point per cell wins, as in VPG's
               `get_heightmap`); depth 0 is "no measurement".
  preprocess   normalise, pad to the contract's padded size, and rotate 8 times with
               OpenCV's `warpAffine` (bilinear), stacked into [8, 4, P, P] float32.
  infer        the onnxruntime package, one session, `intra_op_num_threads` = --threads.
  postprocess  per rotation: OpenCV `resize` up by the output stride (bilinear, half-pixel
               centres), `warpAffine` back by -theta, crop the padding, mask cells without
               depth, then `numpy.argmax` over the 8 maps.
  pose         the argmax cell and its height in base coordinates, and the yaw.

Conventions are the contract's (models/src/rotation.rs): theta_i = i * 180 / 8 degrees,
rotated pixel q reads padded p = c + R(theta_i)(q - c) with c = P / 2. OpenCV interpolates
with 5-bit fixed-point weights and VPG interpolates twice in post-processing, so maps
differ slightly from the Rust pipeline's; the report states how often the argmax agrees.
Lens distortion is ignored (the twin has none), as VPG ignores it.

Inputs: --frames DIR with frames.json ({"depth_scale_m": .., "frames": [NAME, ..]}) and
NAME.color.png (8-bit RGB) + NAME.depth.png (16-bit depth units) per frame; --calibration
(the cell's calibration TOML); --model (ONNX with the hpsg contract in its metadata).
Output: --out JSON with every cycle's stage times (ms) and argmax.
"""
import argparse
import json
import os
import sys
import time
import tomllib

import cv2
import numpy as np
import onnxruntime as ort

# The contract's metadata, read as the parity reference reads it (same folder).
from reference_pipeline import contract_from_metadata

STAGES = ["heightmap", "preprocess", "infer", "postprocess", "pose"]


def load_frames(directory):
    with open(os.path.join(directory, "frames.json")) as f:
        manifest = json.load(f)
    frames = []
    for name in manifest["frames"]:
        bgr = cv2.imread(os.path.join(directory, f"{name}.color.png"), cv2.IMREAD_COLOR)
        depth = cv2.imread(os.path.join(directory, f"{name}.depth.png"), cv2.IMREAD_UNCHANGED)
        if bgr is None or depth is None or depth.dtype != np.uint16 or bgr.shape[:2] != depth.shape:
            sys.exit(f"vpg_pipeline.py: {directory}/{name}: not a colour PNG + 16-bit depth PNG pair of one size")
        frames.append((np.ascontiguousarray(bgr[:, :, ::-1]), depth))
    return float(manifest["depth_scale_m"]), frames


class VpgPipeline:
    def __init__(self, calibration, model, threads):
        cam = calibration["camera"]
        self.fx, self.fy, self.cx, self.cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
        self.depth_correction = cam.get("depth_scale", 1.0)
        pose = cam["base_from_camera"]
        self.rotation = np.array(pose["rotation_matrix"], dtype=np.float64)
        self.translation = np.array(pose["translation_m"], dtype=np.float64)
        ws = calibration["workspace"]
        (self.x_min, self.x_max), (self.y_min, self.y_max) = ws["x_m"], ws["y_m"]
        self.z_bottom, self.z_top = ws["z_m"]
        self.resolution = ws["resolution_m"]
        height, width = cam["height"], cam["width"]
        self.pix_x, self.pix_y = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        contract = contract_from_metadata(meta)
        self.rotations, self.size = contract["rotations"], contract["heightmap_size"]
        self.padded, self.stride = contract["padded_size"], contract["output_stride"]
        self.input_name = contract["input_name"]
        self.color_mean = contract["color_mean"].astype(np.float32)
        self.color_std = contract["color_std"].astype(np.float32)
        self.height_mean, self.height_std = contract["height_mean"], contract["height_std"]
        self.pad = (self.padded - self.size) // 2
        c = self.padded / 2.0
        self.forward, self.backward = [], []
        for i in range(self.rotations):
            t = np.deg2rad(i * 180.0 / self.rotations)
            cos, sin = np.cos(t), np.sin(t)
            # dst -> src maps for WARP_INVERSE_MAP: forward reads p = c + R(t)(q - c),
            # backward reads q = c + R(-t)(p - c).
            self.forward.append(np.array([[cos, -sin, c - cos * c + sin * c], [sin, cos, c - sin * c - cos * c]]))
            self.backward.append(np.array([[cos, sin, c - cos * c - sin * c], [-sin, cos, c + sin * c - cos * c]]))
        self.nothing = np.concatenate([-self.color_mean / self.color_std, [-self.height_mean / self.height_std]])
        cv2.setNumThreads(threads)

    def heightmap(self, color, depth_units, depth_scale_m):
        z = depth_units.astype(np.float64) * (depth_scale_m * self.depth_correction)
        x = (self.pix_x - self.cx) * z / self.fx
        y = (self.pix_y - self.cy) * z / self.fy
        measured = (z > 0).reshape(-1)
        points = np.stack([x, y, z], axis=-1).reshape(-1, 3)[measured] @ self.rotation.T + self.translation
        colors = color.reshape(-1, 3)[measured]
        order = np.argsort(points[:, 2], kind="stable")
        points, colors = points[order], colors[order]
        inside = (
            (points[:, 0] >= self.x_min)
            & (points[:, 0] < self.x_max)
            & (points[:, 1] >= self.y_min)
            & (points[:, 1] < self.y_max)
            & (points[:, 2] <= self.z_top)
        )
        points, colors = points[inside], colors[inside]
        col = np.floor((points[:, 0] - self.x_min) / self.resolution).astype(np.int64)
        row = np.floor((points[:, 1] - self.y_min) / self.resolution).astype(np.int64)
        keep = (col >= 0) & (col < self.size) & (row >= 0) & (row < self.size)
        col, row, points, colors = col[keep], row[keep], points[keep], colors[keep]
        s = self.size
        color_hm = np.zeros((s, s, 3), dtype=np.uint8)
        height_hm = np.zeros((s, s), dtype=np.float32)
        valid = np.zeros((s, s), dtype=bool)
        # Sorted by z ascending: the last write to a cell is its highest point.
        color_hm[row, col] = colors
        height_hm[row, col] = np.maximum(points[:, 2] - self.z_bottom, 0.0)
        valid[row, col] = True
        return color_hm, height_hm, valid

    def preprocess(self, color_hm, height_hm):
        p, pad, s = self.padded, self.pad, self.size
        canvas = np.empty((p, p, 4), dtype=np.float32)
        canvas[:] = self.nothing
        canvas[pad : pad + s, pad : pad + s, :3] = (color_hm / 255.0 - self.color_mean) / self.color_std
        canvas[pad : pad + s, pad : pad + s, 3] = (height_hm - self.height_mean) / self.height_std
        batch = np.empty((self.rotations, 4, p, p), dtype=np.float32)
        border = tuple(float(v) for v in self.nothing)
        for i, m in enumerate(self.forward):
            rotated = cv2.warpAffine(
                canvas, m, (p, p), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT, borderValue=border,
            )
            batch[i] = rotated.transpose(2, 0, 1)
        return batch

    def infer(self, batch):
        return self.session.run(None, {self.input_name: batch})[0]

    def postprocess(self, out, valid):
        p, pad, s = self.padded, self.pad, self.size
        q = np.empty((self.rotations, s, s), dtype=np.float32)
        for i, m in enumerate(self.backward):
            up = cv2.resize(out[i, 0], (p, p), interpolation=cv2.INTER_LINEAR)
            back = cv2.warpAffine(up, m, (p, p), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
            q[i] = back[pad : pad + s, pad : pad + s]
        q[:, ~valid] = -np.inf
        flat = int(np.argmax(q))
        return flat // (s * s), (flat % (s * s)) // s, flat % s

    def pose(self, best, height_hm):
        rotation, row, col = best
        x = self.x_min + (col + 0.5) * self.resolution
        y = self.y_min + (row + 0.5) * self.resolution
        z = self.z_bottom + float(height_hm[row, col])
        return x, y, z, np.deg2rad(rotation * 180.0 / self.rotations)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", required=True)
    ap.add_argument("--calibration", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if a.cycles < 1:
        sys.exit("vpg_pipeline.py: --cycles must be at least 1")
    with open(a.calibration, "rb") as f:
        calibration = tomllib.load(f)
    depth_scale_m, frames = load_frames(a.frames)
    if not frames:
        sys.exit(f"vpg_pipeline.py: {a.frames}/frames.json lists no frames")
    vpg = VpgPipeline(calibration, a.model, a.threads)
    times = {k: [] for k in STAGES + ["frame_to_grasp"]}
    argmax = []
    for cycle in range(a.warmup + a.cycles):
        color, depth = frames[cycle % len(frames)]
        t0 = time.perf_counter_ns()
        color_hm, height_hm, valid = vpg.heightmap(color, depth, depth_scale_m)
        t1 = time.perf_counter_ns()
        batch = vpg.preprocess(color_hm, height_hm)
        t2 = time.perf_counter_ns()
        out = vpg.infer(batch)
        t3 = time.perf_counter_ns()
        best = vpg.postprocess(out, valid)
        t4 = time.perf_counter_ns()
        vpg.pose(best, height_hm)
        t5 = time.perf_counter_ns()
        if cycle < a.warmup:
            continue
        for k, (s, e) in zip(STAGES + ["frame_to_grasp"], [(t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t0, t5)]):
            times[k].append((e - s) / 1e6)
        if cycle - a.warmup < len(frames):
            argmax.append(list(best))
    result = {
        "implementation": "VPG-style Python (numpy heightmap, OpenCV warpAffine rotations, onnxruntime)",
        "versions": {"python": sys.version.split()[0], "numpy": np.__version__, "opencv": cv2.__version__, "onnxruntime": ort.__version__},
        "threads": a.threads,
        "cycles": a.cycles,
        "stages_ms": times,
        "argmax_per_frame": argmax,
    }
    with open(a.out, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main()
