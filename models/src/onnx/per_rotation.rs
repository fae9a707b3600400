//! The per-rotation form of a model: the same graph, run on a few rotations at a time.
//!
//! The contract's graph takes the whole `[8, 4, P, P]` batch. A fully convolutional
//! network treats the 8 rotations independently, so running it 4 times on `[2, 4, P, P]`
//! (or 8 times on `[1, 4, P, P]`) gives the same numbers (ONNX Runtime's CPU kernels compute each batch element alone;
//! `tests/pipelined.rs` checks equality on twin frames). The pipelined front end
//! ([`crate::pipelined`]) uses that to pre-process the next rotations while ONNX Runtime
//! runs these.
//!
//! [`per_rotation_graph`] proves the independence from the graph before it rewrites
//! anything: every node of the main graph must be an operator that computes each batch
//! element from that element alone (rule `rotations-independent`). A `Reshape`, `Flatten`,
//! `Gather`, `Concat`, a reduction or a function call could mix rotations or depend on the
//! batch size, so a graph with one is refused, naming the node. Elementwise binary
//! operators are allowed: a constant operand with a batch axis of 8 would broadcast a
//! two-rotation input back to 8, and the loader's output-shape probe of the per-rotation
//! session (rule `runtime-output-shape`) refuses that.
//!
//! The rewrite declares the first axis of the graph's input and output symbolic
//! (`rotations`) and drops `value_info` (shape hints for intermediate tensors, which
//! would still say 8; ONNX Runtime infers them again). Nothing else changes.

use super::proto::ModelProto;
use super::proto::tensor_shape_proto::dimension;
use super::proto::type_proto::Value;
use crate::error::{ContractViolation, Rule};

/// Operators that compute each batch element from that element alone (for the binary
/// ones, see the module docs).
const PER_ELEMENT_OPS: [&str; 22] = [
    "Conv",
    "ConvTranspose",
    "Relu",
    "LeakyRelu",
    "PRelu",
    "Sigmoid",
    "Tanh",
    "Clip",
    "Elu",
    "Selu",
    "HardSigmoid",
    "BatchNormalization",
    "MaxPool",
    "AveragePool",
    "Identity",
    "Add",
    "Sub",
    "Mul",
    "Div",
    "QuantizeLinear",
    "DequantizeLinear",
    "QLinearConv",
];

/// Name of the symbolic first axis of the per-rotation graph.
pub const ROTATION_AXIS: &str = "rotations";

/// The model with a symbolic first axis on its input and output, if its rotations are
/// independent (rule `rotations-independent`). `model` has passed the contract checks.
pub fn per_rotation_graph(model: &ModelProto) -> Result<ModelProto, ContractViolation> {
    let Some(graph) = model.graph.as_ref() else {
        return Err(ContractViolation::new(Rule::OnnxDecodable, "the ONNX model has no graph"));
    };
    if let Some(node) = graph.node.iter().find(|n| !n.domain().is_empty() || !PER_ELEMENT_OPS.contains(&n.op_type())) {
        let op = if node.domain().is_empty() {
            node.op_type().to_owned()
        } else {
            format!("{}.{}", node.domain(), node.op_type())
        };
        return Err(ContractViolation::new(
            Rule::RotationsIndependent,
            format!(
                "node `{}` is a `{op}`, which may mix rotations or depend on the batch size; per-rotation runs \
                 need a graph of per-element operators only ({}); run this model batched",
                node.name(),
                PER_ELEMENT_OPS.join(", ")
            ),
        ));
    }
    let mut split = model.clone();
    let Some(graph) = split.graph.as_mut() else {
        return Err(ContractViolation::new(Rule::OnnxDecodable, "the ONNX model has no graph"));
    };
    let initializers: Vec<String> = graph.initializer.iter().map(|t| t.name().to_owned()).collect();
    let outlets = graph.input.iter_mut().filter(|i| !initializers.iter().any(|n| n == i.name()));
    for outlet in outlets.chain(graph.output.iter_mut()) {
        let Some(Value::TensorType(tensor)) = outlet.r#type.as_mut().and_then(|t| t.value.as_mut()) else { continue };
        if let Some(first) = tensor.shape.as_mut().and_then(|s| s.dim.first_mut()) {
            first.value = Some(dimension::Value::DimParam(ROTATION_AXIS.to_owned()));
        }
    }
    graph.value_info.clear();
    Ok(split)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::proto::Dim;
    use crate::onnx::summarize;
    use crate::reference::{ReferenceNetConfig, reference_model};

    fn reference() -> ModelProto {
        reference_model(7, &ReferenceNetConfig::default()).expect("reference model")
    }

    #[test]
    fn the_first_axis_becomes_symbolic_and_nothing_else_changes() {
        let model = reference();
        let split = per_rotation_graph(&model).expect("a conv net is per-rotation");
        let (before, after) = (summarize(&model), summarize(&split));
        for (b, a) in before.inputs.iter().zip(&after.inputs).chain(before.outputs.iter().zip(&after.outputs)) {
            let (b, a) = (b.dims.as_ref().expect("declared"), a.dims.as_ref().expect("declared"));
            assert_eq!(a[0], Dim::Symbolic(ROTATION_AXIS.to_owned()));
            assert_eq!(a[1..], b[1..]);
        }
        assert_eq!(before.ops, after.ops);
        assert_eq!(before.parameter_count, after.parameter_count);
        assert_eq!(model.metadata_props, split.metadata_props);
    }

    #[test]
    fn a_graph_that_could_mix_rotations_is_refused_naming_the_node() {
        let mut model = reference();
        let graph = model.graph.as_mut().expect("graph");
        graph.node[1].op_type = Some("Reshape".to_owned());
        graph.node[1].name = Some("mixer".to_owned());
        let err = per_rotation_graph(&model).expect_err("a Reshape may mix rotations");
        assert_eq!(err.rule, Rule::RotationsIndependent);
        assert!(err.detail.contains("`mixer` is a `Reshape`"), "{}", err.detail);

        let mut custom = reference();
        custom.graph.as_mut().expect("graph").node[0].domain = Some("com.example".to_owned());
        let err = per_rotation_graph(&custom).expect_err("a custom-domain op is unknown");
        assert!(err.detail.contains("com.example.Conv"), "{}", err.detail);
    }
}
