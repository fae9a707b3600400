//! # hpsg-models — ONNX policy runtime (work in progress)
