//! `hpsg model inspect FILE`: the contract and graph facts of a model file, as a
//! serialisable report.
//!
//! A file that cannot be read or decoded is an error (there is nothing to report). A
//! decodable file that breaks the contract gives a report with `accepted: false` and the
//! first violation, so the operator sees *why* next to everything else the file says;
//! the CLI should exit non-zero in that case. Only the static rules are checked: the
//! runtime rules (`runtime-load`, `runtime-output-shape`, `runtime-finite-outputs`) need ONNX Runtime and are
//! checked by [`crate::pipeline::Pipeline::load`].

use std::path::Path;

use serde::Serialize;

use crate::contract::ModelContract;
use crate::error::{ModelError, Rule};
use crate::onnx::GraphSummary;

/// The first broken rule, for the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViolationReport {
    /// Rule identifier (`finite-weights`, ...).
    pub rule: Rule,
    /// What exactly is wrong.
    pub detail: String,
}

/// What `inspect` found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContractReport {
    /// The file inspected.
    pub path: String,
    /// File size in bytes.
    pub file_bytes: u64,
    /// CRC-32 (IEEE) of the file, to tell copies apart at a glance.
    pub crc32: String,
    /// Whether every static rule holds.
    pub accepted: bool,
    /// The first broken rule, if any.
    pub violation: Option<ViolationReport>,
    /// The parsed contract, if the metadata parsed (even when a later rule broke).
    pub contract: Option<ModelContract>,
    /// Graph facts, including all metadata.
    pub graph: GraphSummary,
}

/// Inspects a model file.
pub fn inspect(path: &Path) -> Result<ContractReport, ModelError> {
    let bytes = std::fs::read(path).map_err(|error| ModelError::Unreadable { path: path.to_owned(), error })?;
    inspect_bytes(&bytes, path)
}

/// Inspects model bytes; `label` is reported as the path.
pub fn inspect_bytes(bytes: &[u8], label: &Path) -> Result<ContractReport, ModelError> {
    let model =
        crate::onnx::decode(bytes).map_err(|violation| ModelError::Refused { path: label.to_owned(), violation })?;
    let graph = crate::onnx::summarize(&model);
    let contract = ModelContract::from_metadata(&graph.metadata).ok();
    let violation =
        crate::onnx::validate_model(&model, None).err().map(|v| ViolationReport { rule: v.rule, detail: v.detail });
    Ok(ContractReport {
        path: label.display().to_string(),
        file_bytes: bytes.len() as u64,
        crc32: format!("{:08x}", crc32fast::hash(bytes)),
        accepted: violation.is_none(),
        violation,
        contract,
        graph,
    })
}
