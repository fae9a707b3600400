//! Writing ONNX files from Rust: a small graph builder over the [`crate::onnx::proto`] messages,
//! enough for fully convolutional Q networks (Conv, BatchNormalization, Relu, ...), and
//! the contract metadata writer.
//!
//! Files are written at opset 18, IR version 8 (ONNX 1.13), which ONNX Runtime 1.32 and
//! burn-onnx both handle. Initializers are stored as little-endian `raw_data`.

use crate::contract::ModelContract;
use crate::onnx::proto::{
    AttributeProto, Dim, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto, TensorProto,
    ValueInfoProto, attribute_type,
};

/// ONNX opset written by this crate.
pub const OPSET: i64 = 18;
/// ONNX IR version written by this crate (the one that introduced opset 18).
pub const IR_VERSION: i64 = 8;

/// An integer-list attribute.
pub fn attr_ints(name: &str, values: &[i64]) -> AttributeProto {
    AttributeProto {
        name: Some(name.to_owned()),
        r#type: Some(attribute_type::INTS),
        ints: values.to_vec(),
        ..Default::default()
    }
}

/// An integer attribute.
pub fn attr_int(name: &str, value: i64) -> AttributeProto {
    AttributeProto {
        name: Some(name.to_owned()),
        r#type: Some(attribute_type::INT),
        i: Some(value),
        ..Default::default()
    }
}

/// A float attribute.
pub fn attr_float(name: &str, value: f32) -> AttributeProto {
    AttributeProto {
        name: Some(name.to_owned()),
        r#type: Some(attribute_type::FLOAT),
        f: Some(value),
        ..Default::default()
    }
}

/// Fixed dims from a shape.
pub fn fixed(shape: &[usize]) -> Vec<Dim> {
    shape.iter().map(|&d| Dim::Fixed(d as i64)).collect()
}

/// Parameters of one 2-D convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Square kernel side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Dilation.
    pub dilation: usize,
}

impl ConvSpec {
    /// Weight elements, `out * in * k * k`.
    pub fn weight_len(&self) -> usize {
        self.out_channels * self.in_channels * self.kernel * self.kernel
    }

    /// "Same" padding for odd kernels: `dilation * (kernel - 1) / 2`.
    pub fn pad(&self) -> usize {
        self.dilation * (self.kernel - 1) / 2
    }
}

/// Accumulates nodes and initializers of one graph.
#[derive(Debug, Default)]
pub struct GraphBuilder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
}

impl GraphBuilder {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a float32 initializer and returns its name.
    pub fn initializer(&mut self, name: &str, dims: &[i64], data: &[f32]) -> String {
        self.initializers.push(TensorProto::from_f32(name, dims, data));
        name.to_owned()
    }

    /// Adds a node.
    pub fn node(&mut self, op: &str, name: &str, inputs: &[&str], outputs: &[&str], attributes: Vec<AttributeProto>) {
        self.nodes.push(NodeProto {
            op_type: Some(op.to_owned()),
            name: Some(name.to_owned()),
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: outputs.iter().map(|s| (*s).to_owned()).collect(),
            attribute: attributes,
            ..Default::default()
        });
    }

    /// Adds `Conv` (with bias if given) reading `input`; returns the output name `{name}.out`.
    pub fn conv(&mut self, name: &str, input: &str, spec: ConvSpec, weight: &[f32], bias: Option<&[f32]>) -> String {
        let (o, i, k) = (spec.out_channels as i64, spec.in_channels as i64, spec.kernel as i64);
        let w = self.initializer(&format!("{name}.weight"), &[o, i, k, k], weight);
        let b = bias.map(|b| self.initializer(&format!("{name}.bias"), &[o], b));
        let out = format!("{name}.out");
        let pad = spec.pad() as i64;
        let mut inputs = vec![input, w.as_str()];
        if let Some(b) = &b {
            inputs.push(b);
        }
        self.node(
            "Conv",
            name,
            &inputs,
            &[&out],
            vec![
                attr_ints("kernel_shape", &[k, k]),
                attr_ints("strides", &[spec.stride as i64; 2]),
                attr_ints("pads", &[pad; 4]),
                attr_ints("dilations", &[spec.dilation as i64; 2]),
                attr_int("group", 1),
            ],
        );
        out
    }

    /// Adds inference-mode `BatchNormalization`; returns `{name}.out`.
    /// `params` = (scale, bias, running mean, running variance), each `channels` long.
    pub fn batch_norm(&mut self, name: &str, input: &str, params: [&[f32]; 4], epsilon: f32) -> String {
        let c = params[0].len() as i64;
        let names: Vec<String> = ["scale", "bias", "mean", "var"]
            .iter()
            .zip(params)
            .map(|(suffix, data)| self.initializer(&format!("{name}.{suffix}"), &[c], data))
            .collect();
        let out = format!("{name}.out");
        let mut inputs = vec![input];
        inputs.extend(names.iter().map(String::as_str));
        self.node("BatchNormalization", name, &inputs, &[&out], vec![attr_float("epsilon", epsilon)]);
        out
    }

    /// Adds `Relu`; returns `{name}.out`.
    pub fn relu(&mut self, name: &str, input: &str) -> String {
        let out = format!("{name}.out");
        self.node("Relu", name, &[input], &[&out], vec![]);
        out
    }

    /// Renames the last node's first output to `name` (the graph output).
    pub fn rename_last_output(&mut self, name: &str) {
        if let Some(o) = self.nodes.last_mut().and_then(|n| n.output.first_mut()) {
            *o = name.to_owned();
        }
    }

    /// The finished model: graph inputs/outputs declared with fixed shapes from the
    /// contract, and the contract written as metadata.
    pub fn finish(self, graph_name: &str, contract: &ModelContract, producer_version: &str) -> ModelProto {
        let graph = GraphProto {
            name: Some(graph_name.to_owned()),
            node: self.nodes,
            initializer: self.initializers,
            input: vec![ValueInfoProto::tensor_f32(&contract.input_name, fixed(&contract.input_shape()))],
            output: vec![ValueInfoProto::tensor_f32(&contract.output_name, fixed(&contract.output_shape()))],
            ..Default::default()
        };
        let mut model = ModelProto {
            ir_version: Some(IR_VERSION),
            opset_import: vec![OperatorSetIdProto::new("", OPSET)],
            producer_name: Some("hpsg-models".to_owned()),
            producer_version: Some(producer_version.to_owned()),
            graph: Some(graph),
            ..Default::default()
        };
        set_contract(&mut model, contract);
        model
    }
}

/// Replaces the model's `hpsg.*` metadata with `contract`; every other field of the model,
/// other metadata keys included, is kept as it is.
pub fn set_contract(model: &mut ModelProto, contract: &ModelContract) {
    model.metadata_props.retain(|e| !e.key().starts_with(crate::contract::keys::PREFIX));
    model.metadata_props.extend(contract.to_metadata().into_iter().map(|(k, v)| StringStringEntryProto::new(k, v)));
}
