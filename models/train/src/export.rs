//! ONNX export through burn-onnx, stamped with the model contract.
//!
//! burn-onnx traces one forward pass of a `valid()` copy of the network (the exporter
//! leaves the module it captured unusable, hence the copy) on a `[8, 4, P, P]` sample and
//! writes an opset-18 graph with embedded weights ([`burn_onnx_bytes`]; each trace numbers
//! its intermediate tensors on from the last, so two exports differ in those names). It cannot set
//! `metadata_props` and names the graph's input and output itself, so the bytes then go
//! through `hpsg_models::onnx` (prost messages generated from the full ONNX schema, so
//! decode → encode keeps every field burn-onnx wrote): the input and output are renamed to
//! the contract's names (`heightmaps`, `q`), the contract metadata is written, and the
//! result must pass `hpsg_models::onnx::validate_model` before anything is written to disk
//! ([`stamp_onnx`]).
//! `tests/onnx_roundtrip.rs` proves the round trip changes nothing else.

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use burn_onnx::export::OnnxExporter;
use hpsg_models::contract::{ModelContract, ModelKind, Provenance};
use hpsg_models::export::set_contract;
use hpsg_models::onnx::{decode, encode, validate_model};
use hpsg_models::proto::ModelProto;

use crate::error::TrainError;
use crate::net::{QNet, QNetConfig};

/// The contract an exported policy of this shape carries.
pub fn policy_contract(net: &QNetConfig, provenance: Provenance) -> ModelContract {
    ModelContract::new(ModelKind::Policy, net.output_stride, provenance)
}

/// burn-onnx's export of `net` traced on a zero `input_shape` batch, as it wrote it (no
/// contract metadata, burn-onnx's own input and output names).
pub fn burn_onnx_bytes(net: &QNet, input_shape: [usize; 4]) -> Result<Vec<u8>, TrainError> {
    let sample = Tensor::<4>::zeros(input_shape, &Device::flex());
    let copy = net.valid();
    let onnx = OnnxExporter::new()
        .export(&copy, sample, QNet::forward)
        .map_err(|e| TrainError::Export(format!("burn-onnx: {e}")))?;
    Ok(onnx.as_bytes().to_vec())
}

/// Exports `net` as ONNX bytes meeting `contract` (validated).
pub fn export_onnx(net: &QNet, contract: &ModelContract) -> Result<Vec<u8>, TrainError> {
    stamp_onnx(&burn_onnx_bytes(net, contract.input_shape())?, contract)
}

/// burn-onnx's bytes renamed to and stamped with `contract`, validated.
pub fn stamp_onnx(burn_onnx: &[u8], contract: &ModelContract) -> Result<Vec<u8>, TrainError> {
    let mut model = decode(burn_onnx).map_err(|v| TrainError::Export(format!("re-reading the export: {v}")))?;
    stamp(&mut model, contract)?;
    validate_model(&model, Some(contract.kind)).map_err(|v| TrainError::Export(format!("contract: {v}")))?;
    Ok(encode(&model))
}

/// Exports to `path` (written only if the model validates).
pub fn export_to_file(net: &QNet, contract: &ModelContract, path: &Path) -> Result<(), TrainError> {
    let bytes = export_onnx(net, contract)?;
    std::fs::write(path, bytes).map_err(|e| TrainError::io(path, e))
}

/// Renames the graph's single input and output and replaces the `hpsg.*` metadata.
fn stamp(model: &mut ModelProto, contract: &ModelContract) -> Result<(), TrainError> {
    let graph = model.graph.as_mut().ok_or_else(|| TrainError::Export("export has no graph".into()))?;
    let inits: Vec<&str> = graph.initializer.iter().map(|t| t.name()).collect();
    let inputs: Vec<String> =
        graph.input.iter().map(|i| i.name()).filter(|n| !inits.contains(n)).map(str::to_owned).collect();
    let (old_in, old_out) = match (inputs.as_slice(), graph.output.as_slice()) {
        ([i], [o]) => (i.clone(), o.name().to_owned()),
        _ => {
            return Err(TrainError::Export(format!(
                "expected one input and one output, the export has {} and {}",
                inputs.len(),
                graph.output.len()
            )));
        }
    };
    let rename = |name: &mut String| {
        if *name == old_in {
            contract.input_name.clone_into(name);
        } else if *name == old_out {
            contract.output_name.clone_into(name);
        }
    };
    // Every place a value name can appear: declarations (inputs, outputs, value_info) and
    // node inputs and outputs.
    for vi in graph.input.iter_mut().chain(&mut graph.output).chain(&mut graph.value_info) {
        vi.name.iter_mut().for_each(rename);
    }
    for node in &mut graph.node {
        node.input.iter_mut().chain(node.output.iter_mut()).for_each(rename);
    }
    set_contract(model, contract);
    model.producer_name = Some("hpsg-train (burn-onnx 0.22)".to_owned());
    model.producer_version = Some(env!("CARGO_PKG_VERSION").to_owned());
    Ok(())
}
