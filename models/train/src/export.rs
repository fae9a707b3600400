//! ONNX export through burn-onnx, stamped with the model contract.
//!
//! burn-onnx traces one forward pass of a `valid()` copy of the network (the exporter
//! leaves the module it captured unusable, hence the copy) on a `[8, 4, P, P]` sample and
//! writes an opset-18 graph with embedded weights. It cannot set `metadata_props` and
//! names the graph's input and output itself, so the bytes then go through the
//! hand-written codec of `hpsg_models::onnx`: the input and output are renamed to the
//! contract's names (`heightmaps`, `q`), the contract metadata is written, and the result
//! must pass `hpsg_models::onnx::validate_model` before anything is written to disk.

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use burn_onnx::export::OnnxExporter;
use hpsg_models::contract::{ModelContract, ModelKind, Provenance, keys};
use hpsg_models::onnx::{decode, encode, validate_model};
use hpsg_models::proto::ModelProto;

use crate::error::TrainError;
use crate::net::{QNet, QNetConfig};

/// The contract an exported policy of this shape carries.
pub fn policy_contract(net: &QNetConfig, provenance: Provenance) -> ModelContract {
    ModelContract::new(ModelKind::Policy, net.output_stride, provenance)
}

/// Exports `net` as ONNX bytes meeting `contract` (validated).
pub fn export_onnx(net: &QNet, contract: &ModelContract) -> Result<Vec<u8>, TrainError> {
    let device = Device::flex();
    let [r, c, p, _] = contract.input_shape();
    let sample = Tensor::<4>::zeros([r, c, p, p], &device);
    let copy = net.valid();
    let onnx = OnnxExporter::new()
        .export(&copy, sample, QNet::forward)
        .map_err(|e| TrainError::Export(format!("burn-onnx: {e}")))?;
    let mut model = decode(onnx.as_bytes()).map_err(|v| TrainError::Export(format!("re-reading the export: {v}")))?;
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
    let inits: Vec<String> = graph.initializer.iter().map(|t| t.name.clone()).collect();
    let inputs: Vec<String> = graph.input.iter().map(|i| i.name.clone()).filter(|n| !inits.contains(n)).collect();
    let (old_in, old_out) = match (inputs.as_slice(), graph.output.as_slice()) {
        ([i], [o]) => (i.clone(), o.name.clone()),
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
    for vi in graph.input.iter_mut().chain(graph.output.iter_mut()) {
        rename(&mut vi.name);
    }
    for node in &mut graph.node {
        node.input.iter_mut().chain(node.output.iter_mut()).for_each(rename);
    }
    model.metadata_props.retain(|(k, _)| !k.starts_with(keys::PREFIX));
    model.metadata_props.extend(contract.to_metadata());
    model.producer_name = "hpsg-train (burn-onnx 0.22)".to_owned();
    model.producer_version = env!("CARGO_PKG_VERSION").to_owned();
    Ok(())
}
