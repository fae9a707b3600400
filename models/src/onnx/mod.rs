//! Reading ONNX files without ONNX Runtime: decode the protobuf, check the contract
//! (metadata, graph signature, weights), and summarise the graph for `inspect`.
//!
//! Everything here is pure Rust ([`proto`], a small hand-written codec), so a model can be
//! checked — and refused with a precise [`ContractViolation`] — before any native code
//! sees it, and `hpsg model inspect` works on a machine without the runtime library.
//! ONNX Runtime's own checks come after these, in [`crate::runtime`].

pub mod proto;
mod wire;

pub use self::wire::WireError;

use std::collections::BTreeMap;

use serde::Serialize;

use self::proto::{DATA_LOCATION_EXTERNAL, data_type};
pub use self::proto::{Dim, GraphProto, ModelProto, NodeProto, TensorProto, TypeProto, ValueInfoProto};

use crate::contract::{INPUT_CHANNELS, ModelContract, ModelKind, keys};
use crate::error::{ContractViolation, Rule};

/// A graph input or output as declared in the file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TensorSignature {
    /// Tensor name.
    pub name: String,
    /// ONNX element type name (`FLOAT`, `INT64`, ...), `NON_TENSOR(sequence)` etc. for
    /// non-tensor values, or `UNDECLARED` when the file gives no type.
    pub elem_type: String,
    /// Declared dimensions; `None` when the file declares no shape at all.
    pub dims: Option<Vec<Dim>>,
}

/// Facts about the graph, for `inspect` and error messages.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraphSummary {
    /// ONNX IR version.
    pub ir_version: i64,
    /// `(domain, version)` of every imported opset (`""` is the default ONNX domain).
    pub opsets: Vec<(String, i64)>,
    /// Producer name and version.
    pub producer: String,
    /// Graph name.
    pub graph_name: String,
    /// Graph inputs that are not initializers.
    pub inputs: Vec<TensorSignature>,
    /// Graph outputs.
    pub outputs: Vec<TensorSignature>,
    /// Number of nodes in the main graph.
    pub node_count: usize,
    /// Node count per op type.
    pub ops: BTreeMap<String, usize>,
    /// Number of initializers.
    pub initializer_count: usize,
    /// Total number of weight elements in initializers.
    pub parameter_count: u64,
    /// All `metadata_props`, in file order.
    pub metadata: Vec<(String, String)>,
}

/// Decodes an ONNX file. Rule `onnx-decodable`.
pub fn decode(bytes: &[u8]) -> Result<ModelProto, ContractViolation> {
    let model = ModelProto::decode(bytes).map_err(|e| {
        ContractViolation::new(
            Rule::OnnxDecodable,
            format!("the file is not an ONNX model (protobuf decode failed: {e})"),
        )
    })?;
    if model.graph.is_none() {
        return Err(ContractViolation::new(Rule::OnnxDecodable, "the ONNX model has no graph"));
    }
    Ok(model)
}

/// Encodes a model to bytes.
pub fn encode(model: &ModelProto) -> Vec<u8> {
    model.encode()
}

/// The facts `inspect` reports.
pub fn summarize(model: &ModelProto) -> GraphSummary {
    let empty = GraphProto::default();
    let graph = model.graph.as_ref().unwrap_or(&empty);
    let mut ops = BTreeMap::new();
    for node in &graph.node {
        *ops.entry(node.op_type.clone()).or_insert(0) += 1;
    }
    GraphSummary {
        ir_version: model.ir_version,
        opsets: model.opset_import.clone(),
        producer: format!("{} {}", model.producer_name, model.producer_version).trim().to_owned(),
        graph_name: graph.name.clone(),
        inputs: graph_inputs(graph).map(signature).collect(),
        outputs: graph.output.iter().map(signature).collect(),
        node_count: graph.node.len(),
        ops,
        initializer_count: graph.initializer.len(),
        parameter_count: graph.initializer.iter().map(|t| t.dims.iter().product::<i64>().max(0) as u64).sum(),
        metadata: metadata(model),
    }
}

/// `metadata_props` as key/value pairs.
pub fn metadata(model: &ModelProto) -> Vec<(String, String)> {
    model.metadata_props.clone()
}

/// Checks every static rule of the contract (rules 2 to 6 of [`crate::contract`]), with
/// rule 4 (`kind`) only if `expected_kind` is given, and returns the parsed contract.
pub fn validate_model(
    model: &ModelProto,
    expected_kind: Option<ModelKind>,
) -> Result<ModelContract, ContractViolation> {
    let contract = ModelContract::from_metadata(&metadata(model))?;
    if let Some(kind) = expected_kind
        && contract.kind != kind
    {
        return Err(ContractViolation::new(
            Rule::Kind,
            format!("the model is a `{}` model (`{}`), a `{kind}` model was asked for", contract.kind, keys::KIND),
        ));
    }
    check_signature(model, &contract)?;
    check_weights(model)?;
    Ok(contract)
}

/// Rule 5: one input and one output, named, float32, rank 4, right channels and sizes.
pub fn check_signature(model: &ModelProto, contract: &ModelContract) -> Result<(), ContractViolation> {
    let empty = GraphProto::default();
    let graph = model.graph.as_ref().unwrap_or(&empty);
    let inputs: Vec<&ValueInfoProto> = graph_inputs(graph).collect();
    if inputs.len() != 1 || graph.output.len() != 1 {
        let names =
            |v: &mut dyn Iterator<Item = &ValueInfoProto>| v.map(|i| i.name.as_str()).collect::<Vec<_>>().join(", ");
        return Err(ContractViolation::new(
            Rule::SingleInputOutput,
            format!(
                "the graph has {} inputs [{}] and {} outputs [{}], the contract requires exactly one of each",
                inputs.len(),
                names(&mut inputs.iter().copied()),
                graph.output.len(),
                names(&mut graph.output.iter())
            ),
        ));
    }
    let checks = [
        ("input", inputs[0], &contract.input_name, contract.input_shape(), INPUT_CHANNELS),
        ("output", &graph.output[0], &contract.output_name, contract.output_shape(), 1),
    ];
    for (role, vi, name, shape, channels) in checks {
        if &vi.name != name {
            return Err(ContractViolation::new(
                Rule::IoNames,
                format!("graph {role} is named `{}`, the metadata says `{name}`", vi.name),
            ));
        }
        let sig = signature(vi);
        if sig.elem_type != "FLOAT" {
            return Err(ContractViolation::new(
                Rule::ElementType,
                format!("{role} `{name}` is {}, the contract requires FLOAT (float32)", sig.elem_type),
            ));
        }
        // An undeclared shape is allowed (ONNX permits it); the runtime checks then decide.
        let Some(dims) = sig.dims else { continue };
        if dims.len() != 4 {
            return Err(ContractViolation::new(
                Rule::Rank,
                format!("{role} `{name}` has rank {}, the contract requires rank 4 {shape:?}", dims.len()),
            ));
        }
        if let Dim::Fixed(c) = dims[1]
            && c != channels as i64
        {
            return Err(ContractViolation::new(
                Rule::Channels,
                format!(
                    "{role} `{name}` has {c} channels, the contract requires {channels}{}",
                    if role == "input" { " (r, g, b, height)" } else { " (one Q value per pixel)" }
                ),
            ));
        }
        for (axis, (d, &want)) in dims.iter().zip(&shape).enumerate() {
            if let Dim::Fixed(v) = d
                && *v != want as i64
            {
                return Err(ContractViolation::new(
                    Rule::Shape,
                    format!("{role} `{name}` axis {axis} is {v}, the contract's shape is {shape:?}"),
                ));
            }
        }
    }
    Ok(())
}

/// Rule 6: weights embedded and finite, everywhere weights can hide.
pub fn check_weights(model: &ModelProto) -> Result<(), ContractViolation> {
    if let Some(g) = &model.graph {
        check_graph_weights(g, "graph")?;
    }
    for (name, nodes) in &model.functions {
        check_nodes(nodes, &format!("function `{name}`"))?;
    }
    for (i, (init, algo)) in model.training_info.iter().enumerate() {
        for (label, g) in [("initialization", init), ("algorithm", algo)] {
            if let Some(g) = g.as_ref() {
                check_graph_weights(g, &format!("training_info[{i}].{label}"))?;
            }
        }
    }
    Ok(())
}

fn check_graph_weights(graph: &GraphProto, scope: &str) -> Result<(), ContractViolation> {
    for t in &graph.initializer {
        check_tensor(t, &format!("initializer `{}` in {scope}", t.name))?;
    }
    for s in &graph.sparse_initializer {
        if let Some(values) = s.values.as_ref() {
            check_tensor(values, &format!("sparse initializer `{}` in {scope}", values.name))?;
        }
    }
    check_nodes(&graph.node, scope)
}

fn check_nodes(nodes: &[NodeProto], scope: &str) -> Result<(), ContractViolation> {
    for node in nodes {
        let node_scope = || format!("node `{}` ({}) in {scope}", node.name, node.op_type);
        for attr in &node.attribute {
            if let Some(t) = attr.t.as_ref() {
                check_tensor(t, &format!("attribute `{}` of {}", attr.name, node_scope()))?;
            }
            for t in &attr.tensors {
                check_tensor(t, &format!("attribute `{}` of {}", attr.name, node_scope()))?;
            }
            if let Some(values) = attr.sparse_tensor.as_ref().and_then(|s| s.values.as_ref()) {
                check_tensor(values, &format!("attribute `{}` of {}", attr.name, node_scope()))?;
            }
            if let Some(g) = attr.g.as_ref() {
                check_graph_weights(g, &format!("sub-graph `{}` of {}", attr.name, node_scope()))?;
            }
            for g in &attr.graphs {
                check_graph_weights(g, &format!("sub-graph `{}` of {}", attr.name, node_scope()))?;
            }
            // Float attributes: Constant's `value_float(s)`, but also e.g. BatchNormalization's
            // `epsilon` — a NaN there poisons the output just like a NaN weight.
            if !attr.f.is_finite() {
                return Err(non_finite(
                    &format!("attribute `{}` of {}", attr.name, node_scope()),
                    0,
                    f64::from(attr.f),
                ));
            }
            if let Some(i) = attr.floats.iter().position(|v| !v.is_finite()) {
                let v = f64::from(attr.floats[i]);
                return Err(non_finite(&format!("attribute `{}` of {}", attr.name, node_scope()), i, v));
            }
        }
    }
    Ok(())
}

fn non_finite(what: &str, index: usize, value: f64) -> ContractViolation {
    ContractViolation::new(
        Rule::FiniteWeights,
        format!(
            "{what} holds {value} at element {index}; every weight must be finite (a diverged or corrupted export?)"
        ),
    )
}

/// Checks one tensor's data for NaN / inf and refuses external data.
fn check_tensor(t: &TensorProto, what: &str) -> Result<(), ContractViolation> {
    if t.data_location == DATA_LOCATION_EXTERNAL || !t.external_data.is_empty() {
        return Err(ContractViolation::new(
            Rule::EmbeddedWeights,
            format!("{what} keeps its data in an external file; the contract requires weights embedded in the model"),
        ));
    }
    let raw = &t.raw_data;
    let first_bad: Option<(usize, f64)> = match t.data_type {
        data_type::FLOAT if raw.is_empty() => {
            t.float_data.iter().position(|v| !v.is_finite()).map(|i| (i, f64::from(t.float_data[i])))
        }
        data_type::FLOAT => raw
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .enumerate()
            .find(|(_, v)| !v.is_finite())
            .map(|(i, v)| (i, f64::from(v))),
        data_type::DOUBLE if raw.is_empty() => {
            t.double_data.iter().position(|v| !v.is_finite()).map(|i| (i, t.double_data[i]))
        }
        data_type::DOUBLE => raw
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
            .enumerate()
            .find(|(_, v)| !v.is_finite()),
        // Half floats: raw little-endian u16, or one value per int32_data element. A value
        // is NaN or inf exactly when its exponent bits are all ones.
        data_type::FLOAT16 | data_type::BFLOAT16 => {
            let exp: u16 = if t.data_type == data_type::FLOAT16 { 0x7C00 } else { 0x7F80 };
            if raw.is_empty() {
                t.int32_data.iter().position(|&v| (v as u16) & exp == exp).map(|i| (i, f64::NAN))
            } else {
                raw.chunks_exact(2).position(|b| u16::from_le_bytes([b[0], b[1]]) & exp == exp).map(|i| (i, f64::NAN))
            }
        }
        // Integer, boolean and string tensors cannot hold NaN.
        _ => None,
    };
    match first_bad {
        Some((i, v)) => Err(non_finite(what, i, v)),
        None => Ok(()),
    }
}

/// Graph inputs minus initializers (IR < 4 files list weights as inputs too).
fn graph_inputs(graph: &GraphProto) -> impl Iterator<Item = &ValueInfoProto> {
    graph.input.iter().filter(|i| !graph.initializer.iter().any(|t| t.name == i.name))
}

fn signature(vi: &ValueInfoProto) -> TensorSignature {
    match &vi.r#type {
        Some(TypeProto::Tensor { elem_type, shape }) => {
            TensorSignature { name: vi.name.clone(), elem_type: data_type::name(*elem_type), dims: shape.clone() }
        }
        Some(TypeProto::Other(kind)) => {
            TensorSignature { name: vi.name.clone(), elem_type: format!("NON_TENSOR({kind})"), dims: None }
        }
        None => TensorSignature { name: vi.name.clone(), elem_type: "UNDECLARED".to_owned(), dims: None },
    }
}
