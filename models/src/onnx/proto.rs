//! The ONNX messages this crate reads and writes, as plain owned Rust structs, with a
//! hand-written protobuf codec (field numbers from the official `onnx.proto`).
//!
//! Why not a generated crate: `onnx-protobuf` pins `protobuf` to exactly 3.4.0 through a
//! version check in its generated code, while `burn-onnx` (the training exporter) needs
//! `protobuf` >= 3.7.2 — the two cannot share one workspace lock file. The subset below is
//! ~400 lines, has no dependencies and is fully under our control.
//!
//! The subset covers everything the contract checks look at: metadata, graph inputs and
//! outputs with their types and shapes, nodes with all attribute kinds, initializers,
//! sparse initializers, sub-graphs, functions and training graphs — so no weight can hide
//! from the NaN scan. Fields outside it (doc strings, value_info annotations, ...) are
//! skipped when decoding; decode → encode is therefore lossless only for files this crate
//! wrote. Nesting is limited to [`MAX_DEPTH`] so a hostile file cannot overflow the stack.

use super::wire::{Decoder, Encoder, WireError};

/// Deepest graph → node → attribute → graph nesting accepted.
pub const MAX_DEPTH: usize = 32;

/// ONNX `TensorProto.DataType` codes used here.
pub mod data_type {
    /// float32.
    pub const FLOAT: i32 = 1;
    /// float16.
    pub const FLOAT16: i32 = 10;
    /// float64.
    pub const DOUBLE: i32 = 11;
    /// bfloat16.
    pub const BFLOAT16: i32 = 16;

    /// The ONNX name of a data type code.
    pub fn name(code: i32) -> String {
        const NAMES: [&str; 24] = [
            "UNDEFINED",
            "FLOAT",
            "UINT8",
            "INT8",
            "UINT16",
            "INT16",
            "INT32",
            "INT64",
            "STRING",
            "BOOL",
            "FLOAT16",
            "DOUBLE",
            "UINT32",
            "UINT64",
            "COMPLEX64",
            "COMPLEX128",
            "BFLOAT16",
            "FLOAT8E4M3FN",
            "FLOAT8E4M3FNUZ",
            "FLOAT8E5M2",
            "FLOAT8E5M2FNUZ",
            "UINT4",
            "INT4",
            "FLOAT4E2M1",
        ];
        usize::try_from(code)
            .ok()
            .and_then(|i| NAMES.get(i))
            .map_or_else(|| format!("UNKNOWN({code})"), |s| (*s).to_owned())
    }
}

/// ONNX `AttributeProto.AttributeType` codes.
pub mod attribute_type {
    /// float.
    pub const FLOAT: i32 = 1;
    /// int64.
    pub const INT: i32 = 2;
    /// bytes.
    pub const STRING: i32 = 3;
    /// tensor.
    pub const TENSOR: i32 = 4;
    /// graph.
    pub const GRAPH: i32 = 5;
    /// floats.
    pub const FLOATS: i32 = 6;
    /// ints.
    pub const INTS: i32 = 7;
}

/// `TensorProto.DataLocation.EXTERNAL`.
pub const DATA_LOCATION_EXTERNAL: i32 = 1;

/// One declared dimension of a tensor type.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Dim {
    /// A fixed size.
    Fixed(i64),
    /// A named symbolic size (`"batch"`, `"H"`).
    Symbolic(String),
    /// Not declared.
    Unknown,
}

/// `ModelProto`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelProto {
    /// IR version.
    pub ir_version: i64,
    /// `(domain, version)` opset imports.
    pub opset_import: Vec<(String, i64)>,
    /// Producer name.
    pub producer_name: String,
    /// Producer version.
    pub producer_version: String,
    /// Model version.
    pub model_version: i64,
    /// The main graph.
    pub graph: Option<GraphProto>,
    /// `metadata_props` key/value pairs.
    pub metadata_props: Vec<(String, String)>,
    /// Training graphs (`initialization`, `algorithm`), scanned for weights only.
    pub training_info: Vec<(Option<GraphProto>, Option<GraphProto>)>,
    /// Model-local functions: `(name, nodes)`, scanned for weights only.
    pub functions: Vec<(String, Vec<NodeProto>)>,
}

/// `GraphProto`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GraphProto {
    /// Graph name.
    pub name: String,
    /// Nodes in topological order.
    pub node: Vec<NodeProto>,
    /// Weights.
    pub initializer: Vec<TensorProto>,
    /// Sparse weights.
    pub sparse_initializer: Vec<SparseTensorProto>,
    /// Declared inputs (in IR < 4 files this includes initializers).
    pub input: Vec<ValueInfoProto>,
    /// Declared outputs.
    pub output: Vec<ValueInfoProto>,
}

/// `NodeProto`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeProto {
    /// Input value names.
    pub input: Vec<String>,
    /// Output value names.
    pub output: Vec<String>,
    /// Node name.
    pub name: String,
    /// Operator.
    pub op_type: String,
    /// Operator domain (`""` = ONNX).
    pub domain: String,
    /// Attributes.
    pub attribute: Vec<AttributeProto>,
}

/// `AttributeProto` (type-proto attributes are not kept).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AttributeProto {
    /// Attribute name.
    pub name: String,
    /// [`attribute_type`] code.
    pub r#type: i32,
    /// Float value.
    pub f: f32,
    /// Int value.
    pub i: i64,
    /// String value.
    pub s: Vec<u8>,
    /// Tensor value.
    pub t: Option<TensorProto>,
    /// Graph value.
    pub g: Option<GraphProto>,
    /// Sparse tensor value.
    pub sparse_tensor: Option<SparseTensorProto>,
    /// Float list.
    pub floats: Vec<f32>,
    /// Int list.
    pub ints: Vec<i64>,
    /// String list.
    pub strings: Vec<Vec<u8>>,
    /// Tensor list.
    pub tensors: Vec<TensorProto>,
    /// Graph list.
    pub graphs: Vec<GraphProto>,
    /// Sparse tensor list.
    pub sparse_tensors: Vec<SparseTensorProto>,
}

/// `TensorProto` (string and uint64 payloads are not kept: they hold no float weights).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TensorProto {
    /// Dimensions.
    pub dims: Vec<i64>,
    /// [`data_type`] code.
    pub data_type: i32,
    /// float32 payload (when not in `raw_data`).
    pub float_data: Vec<f32>,
    /// int32/int16/int8/bool/float16 payload.
    pub int32_data: Vec<i64>,
    /// int64 payload.
    pub int64_data: Vec<i64>,
    /// Tensor name.
    pub name: String,
    /// Little-endian payload of any type.
    pub raw_data: Vec<u8>,
    /// External data location entries.
    pub external_data: Vec<(String, String)>,
    /// 0 = embedded, 1 = external.
    pub data_location: i32,
    /// float64 payload.
    pub double_data: Vec<f64>,
}

/// `SparseTensorProto`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SparseTensorProto {
    /// Non-zero values.
    pub values: Option<TensorProto>,
    /// Their indices.
    pub indices: Option<TensorProto>,
    /// Dense shape.
    pub dims: Vec<i64>,
}

/// `ValueInfoProto`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ValueInfoProto {
    /// Value name.
    pub name: String,
    /// Its type; `None` if not declared.
    pub r#type: Option<TypeProto>,
}

/// `TypeProto`, reduced to what the contract needs.
#[derive(Debug, Clone, PartialEq)]
pub enum TypeProto {
    /// A dense tensor: element type and (optional) shape.
    Tensor {
        /// [`data_type`] code.
        elem_type: i32,
        /// Declared dimensions, `None` when no shape is declared.
        shape: Option<Vec<Dim>>,
    },
    /// Sequence, map, optional or sparse tensor.
    Other(&'static str),
}

impl TensorProto {
    /// A float32 tensor with little-endian `raw_data`.
    pub fn from_f32(name: &str, dims: &[i64], data: &[f32]) -> Self {
        Self {
            name: name.to_owned(),
            dims: dims.to_vec(),
            data_type: data_type::FLOAT,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        }
    }
}

impl ValueInfoProto {
    /// A float32 tensor declaration.
    pub fn tensor_f32(name: &str, dims: Vec<Dim>) -> Self {
        Self {
            name: name.to_owned(),
            r#type: Some(TypeProto::Tensor { elem_type: data_type::FLOAT, shape: Some(dims) }),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Decoding

type R<T> = Result<T, WireError>;

fn depth_check(d: &Decoder<'_>, depth: usize) -> R<()> {
    if depth > MAX_DEPTH { Err(d.error(format!("nesting deeper than {MAX_DEPTH} levels"))) } else { Ok(()) }
}

impl ModelProto {
    /// Decodes a `.onnx` file.
    pub fn decode(buf: &[u8]) -> R<Self> {
        let mut d = Decoder::new(buf, "ModelProto");
        let mut m = ModelProto::default();
        while let Some((f, v)) = d.next()? {
            match f {
                1 => m.ir_version = d.int(f, v)?,
                2 => m.producer_name = d.string(f, v)?,
                3 => m.producer_version = d.string(f, v)?,
                5 => m.model_version = d.int(f, v)?,
                7 => m.graph = Some(GraphProto::decode(d.bytes(f, v)?, 1)?),
                8 => m.opset_import.push(decode_opset(d.bytes(f, v)?)?),
                14 => m.metadata_props.push(decode_entry(d.bytes(f, v)?, "StringStringEntryProto")?),
                20 => {
                    let mut t = Decoder::new(d.bytes(f, v)?, "TrainingInfoProto");
                    let (mut init, mut algo) = (None, None);
                    while let Some((f, v)) = t.next()? {
                        match f {
                            1 => init = Some(GraphProto::decode(t.bytes(f, v)?, 1)?),
                            2 => algo = Some(GraphProto::decode(t.bytes(f, v)?, 1)?),
                            _ => {}
                        }
                    }
                    m.training_info.push((init, algo));
                }
                25 => {
                    let mut fd = Decoder::new(d.bytes(f, v)?, "FunctionProto");
                    let (mut name, mut nodes) = (String::new(), Vec::new());
                    while let Some((f, v)) = fd.next()? {
                        match f {
                            1 => name = fd.string(f, v)?,
                            7 => nodes.push(NodeProto::decode(fd.bytes(f, v)?, 1)?),
                            _ => {}
                        }
                    }
                    m.functions.push((name, nodes));
                }
                _ => {}
            }
        }
        Ok(m)
    }

    /// Encodes to `.onnx` bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut e = Encoder::new();
        e.int_nonzero(1, self.ir_version);
        e.string(2, &self.producer_name);
        e.string(3, &self.producer_version);
        e.int_nonzero(5, self.model_version);
        if let Some(g) = &self.graph {
            e.message(7, |m| g.encode_into(m));
        }
        for (domain, version) in &self.opset_import {
            e.message(8, |m| {
                m.string(1, domain);
                m.int(2, *version);
            });
        }
        for (k, v) in &self.metadata_props {
            e.message(14, |m| {
                m.string(1, k);
                m.string(2, v);
            });
        }
        for (init, algo) in &self.training_info {
            e.message(20, |m| {
                if let Some(g) = init {
                    m.message(1, |x| g.encode_into(x));
                }
                if let Some(g) = algo {
                    m.message(2, |x| g.encode_into(x));
                }
            });
        }
        for (name, nodes) in &self.functions {
            e.message(25, |m| {
                m.string(1, name);
                for n in nodes {
                    m.message(7, |x| n.encode_into(x));
                }
            });
        }
        e.finish()
    }
}

fn decode_opset(buf: &[u8]) -> R<(String, i64)> {
    let mut d = Decoder::new(buf, "OperatorSetIdProto");
    let (mut domain, mut version) = (String::new(), 0);
    while let Some((f, v)) = d.next()? {
        match f {
            1 => domain = d.string(f, v)?,
            2 => version = d.int(f, v)?,
            _ => {}
        }
    }
    Ok((domain, version))
}

fn decode_entry(buf: &[u8], message: &'static str) -> R<(String, String)> {
    let mut d = Decoder::new(buf, message);
    let (mut key, mut value) = (String::new(), String::new());
    while let Some((f, v)) = d.next()? {
        match f {
            1 => key = d.string(f, v)?,
            2 => value = d.string(f, v)?,
            _ => {}
        }
    }
    Ok((key, value))
}

impl GraphProto {
    fn decode(buf: &[u8], depth: usize) -> R<Self> {
        let mut d = Decoder::new(buf, "GraphProto");
        depth_check(&d, depth)?;
        let mut g = GraphProto::default();
        while let Some((f, v)) = d.next()? {
            match f {
                1 => g.node.push(NodeProto::decode(d.bytes(f, v)?, depth + 1)?),
                2 => g.name = d.string(f, v)?,
                5 => g.initializer.push(TensorProto::decode(d.bytes(f, v)?)?),
                11 => g.input.push(ValueInfoProto::decode(d.bytes(f, v)?)?),
                12 => g.output.push(ValueInfoProto::decode(d.bytes(f, v)?)?),
                15 => g.sparse_initializer.push(SparseTensorProto::decode(d.bytes(f, v)?)?),
                _ => {}
            }
        }
        Ok(g)
    }

    fn encode_into(&self, e: &mut Encoder) {
        for n in &self.node {
            e.message(1, |m| n.encode_into(m));
        }
        e.string(2, &self.name);
        for t in &self.initializer {
            e.message(5, |m| t.encode_into(m));
        }
        for vi in &self.input {
            e.message(11, |m| vi.encode_into(m));
        }
        for vi in &self.output {
            e.message(12, |m| vi.encode_into(m));
        }
        for s in &self.sparse_initializer {
            e.message(15, |m| s.encode_into(m));
        }
    }
}

impl NodeProto {
    fn decode(buf: &[u8], depth: usize) -> R<Self> {
        let mut d = Decoder::new(buf, "NodeProto");
        depth_check(&d, depth)?;
        let mut n = NodeProto::default();
        while let Some((f, v)) = d.next()? {
            match f {
                1 => n.input.push(d.string(f, v)?),
                2 => n.output.push(d.string(f, v)?),
                3 => n.name = d.string(f, v)?,
                4 => n.op_type = d.string(f, v)?,
                5 => n.attribute.push(AttributeProto::decode(d.bytes(f, v)?, depth + 1)?),
                7 => n.domain = d.string(f, v)?,
                _ => {}
            }
        }
        Ok(n)
    }

    fn encode_into(&self, e: &mut Encoder) {
        for s in &self.input {
            e.bytes(1, s.as_bytes()); // empty names are meaningful (skipped optional inputs)
        }
        for s in &self.output {
            e.bytes(2, s.as_bytes());
        }
        e.string(3, &self.name);
        e.string(4, &self.op_type);
        for a in &self.attribute {
            e.message(5, |m| a.encode_into(m));
        }
        e.string(7, &self.domain);
    }
}

impl AttributeProto {
    fn decode(buf: &[u8], depth: usize) -> R<Self> {
        let mut d = Decoder::new(buf, "AttributeProto");
        depth_check(&d, depth)?;
        let mut a = AttributeProto::default();
        while let Some((f, v)) = d.next()? {
            match f {
                1 => a.name = d.string(f, v)?,
                2 => a.f = d.float(f, v)?,
                3 => a.i = d.int(f, v)?,
                4 => a.s = d.bytes(f, v)?.to_vec(),
                5 => a.t = Some(TensorProto::decode(d.bytes(f, v)?)?),
                6 => a.g = Some(GraphProto::decode(d.bytes(f, v)?, depth + 1)?),
                7 => d.floats(f, v, &mut a.floats)?,
                8 => d.ints(f, v, &mut a.ints)?,
                9 => a.strings.push(d.bytes(f, v)?.to_vec()),
                10 => a.tensors.push(TensorProto::decode(d.bytes(f, v)?)?),
                11 => a.graphs.push(GraphProto::decode(d.bytes(f, v)?, depth + 1)?),
                20 => a.r#type = d.int(f, v)? as i32,
                22 => a.sparse_tensor = Some(SparseTensorProto::decode(d.bytes(f, v)?)?),
                23 => a.sparse_tensors.push(SparseTensorProto::decode(d.bytes(f, v)?)?),
                _ => {}
            }
        }
        Ok(a)
    }

    fn encode_into(&self, e: &mut Encoder) {
        e.string(1, &self.name);
        if self.r#type == attribute_type::FLOAT || self.f != 0.0 {
            e.float(2, self.f);
        }
        if self.r#type == attribute_type::INT || self.i != 0 {
            e.int(3, self.i);
        }
        if self.r#type == attribute_type::STRING || !self.s.is_empty() {
            e.bytes(4, &self.s);
        }
        if let Some(t) = &self.t {
            e.message(5, |m| t.encode_into(m));
        }
        if let Some(g) = &self.g {
            e.message(6, |m| g.encode_into(m));
        }
        e.packed_floats(7, &self.floats);
        e.packed_ints(8, &self.ints);
        for s in &self.strings {
            e.bytes(9, s);
        }
        for t in &self.tensors {
            e.message(10, |m| t.encode_into(m));
        }
        for g in &self.graphs {
            e.message(11, |m| g.encode_into(m));
        }
        e.int_nonzero(20, i64::from(self.r#type));
        if let Some(s) = &self.sparse_tensor {
            e.message(22, |m| s.encode_into(m));
        }
        for s in &self.sparse_tensors {
            e.message(23, |m| s.encode_into(m));
        }
    }
}

impl TensorProto {
    fn decode(buf: &[u8]) -> R<Self> {
        let mut d = Decoder::new(buf, "TensorProto");
        let mut t = TensorProto::default();
        while let Some((f, v)) = d.next()? {
            match f {
                1 => d.ints(f, v, &mut t.dims)?,
                2 => t.data_type = d.int(f, v)? as i32,
                4 => d.floats(f, v, &mut t.float_data)?,
                5 => d.ints(f, v, &mut t.int32_data)?,
                7 => d.ints(f, v, &mut t.int64_data)?,
                8 => t.name = d.string(f, v)?,
                9 => t.raw_data = d.bytes(f, v)?.to_vec(),
                10 => d.doubles(f, v, &mut t.double_data)?,
                13 => t.external_data.push(decode_entry(d.bytes(f, v)?, "StringStringEntryProto")?),
                14 => t.data_location = d.int(f, v)? as i32,
                _ => {}
            }
        }
        Ok(t)
    }

    fn encode_into(&self, e: &mut Encoder) {
        e.packed_ints(1, &self.dims);
        e.int_nonzero(2, i64::from(self.data_type));
        e.packed_floats(4, &self.float_data);
        e.packed_ints(5, &self.int32_data);
        e.packed_ints(7, &self.int64_data);
        e.string(8, &self.name);
        if !self.raw_data.is_empty() {
            e.bytes(9, &self.raw_data);
        }
        e.packed_doubles(10, &self.double_data);
        for (k, v) in &self.external_data {
            e.message(13, |m| {
                m.string(1, k);
                m.string(2, v);
            });
        }
        e.int_nonzero(14, i64::from(self.data_location));
    }
}

impl SparseTensorProto {
    fn decode(buf: &[u8]) -> R<Self> {
        let mut d = Decoder::new(buf, "SparseTensorProto");
        let mut s = SparseTensorProto::default();
        while let Some((f, v)) = d.next()? {
            match f {
                1 => s.values = Some(TensorProto::decode(d.bytes(f, v)?)?),
                2 => s.indices = Some(TensorProto::decode(d.bytes(f, v)?)?),
                3 => d.ints(f, v, &mut s.dims)?,
                _ => {}
            }
        }
        Ok(s)
    }

    fn encode_into(&self, e: &mut Encoder) {
        if let Some(t) = &self.values {
            e.message(1, |m| t.encode_into(m));
        }
        if let Some(t) = &self.indices {
            e.message(2, |m| t.encode_into(m));
        }
        e.packed_ints(3, &self.dims);
    }
}

impl ValueInfoProto {
    fn decode(buf: &[u8]) -> R<Self> {
        let mut d = Decoder::new(buf, "ValueInfoProto");
        let mut vi = ValueInfoProto::default();
        while let Some((f, v)) = d.next()? {
            match f {
                1 => vi.name = d.string(f, v)?,
                2 => vi.r#type = Some(decode_type(d.bytes(f, v)?)?),
                _ => {}
            }
        }
        Ok(vi)
    }

    fn encode_into(&self, e: &mut Encoder) {
        e.string(1, &self.name);
        if let Some(TypeProto::Tensor { elem_type, shape }) = &self.r#type {
            e.message(2, |tp| {
                tp.message(1, |tt| {
                    tt.int(1, i64::from(*elem_type));
                    if let Some(dims) = shape {
                        tt.message(2, |sh| {
                            for dim in dims {
                                sh.message(1, |dm| match dim {
                                    Dim::Fixed(v) => dm.int(1, *v),
                                    Dim::Symbolic(p) => dm.bytes(2, p.as_bytes()),
                                    Dim::Unknown => {}
                                });
                            }
                        });
                    }
                });
            });
        }
    }
}

fn decode_type(buf: &[u8]) -> R<TypeProto> {
    let mut d = Decoder::new(buf, "TypeProto");
    let mut out = TypeProto::Other("undefined");
    while let Some((f, v)) = d.next()? {
        match f {
            1 => {
                let mut t = Decoder::new(d.bytes(f, v)?, "TypeProto.Tensor");
                let (mut elem_type, mut shape) = (0, None);
                while let Some((f, v)) = t.next()? {
                    match f {
                        1 => elem_type = t.int(f, v)? as i32,
                        2 => shape = Some(decode_shape(t.bytes(f, v)?)?),
                        _ => {}
                    }
                }
                out = TypeProto::Tensor { elem_type, shape };
            }
            4 => out = TypeProto::Other("sequence"),
            5 => out = TypeProto::Other("map"),
            8 => out = TypeProto::Other("sparse_tensor"),
            9 => out = TypeProto::Other("optional"),
            _ => {}
        }
    }
    Ok(out)
}

fn decode_shape(buf: &[u8]) -> R<Vec<Dim>> {
    let mut d = Decoder::new(buf, "TensorShapeProto");
    let mut dims = Vec::new();
    while let Some((f, v)) = d.next()? {
        if f != 1 {
            continue;
        }
        let mut dd = Decoder::new(d.bytes(f, v)?, "TensorShapeProto.Dimension");
        let mut dim = Dim::Unknown;
        while let Some((f, v)) = dd.next()? {
            match f {
                1 => dim = Dim::Fixed(dd.int(f, v)?),
                2 => dim = Dim::Symbolic(dd.string(f, v)?),
                _ => {}
            }
        }
        dims.push(dim);
    }
    Ok(dims)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ModelProto {
        let attr = |name: &str, r#type, f, i| AttributeProto { name: name.into(), r#type, f, i, ..Default::default() };
        ModelProto {
            ir_version: 8,
            opset_import: vec![(String::new(), 18)],
            producer_name: "unit".into(),
            producer_version: "1".into(),
            model_version: 0,
            graph: Some(GraphProto {
                name: "g".into(),
                node: vec![NodeProto {
                    input: vec!["x".into(), String::new(), "w".into()],
                    output: vec!["y".into()],
                    name: "n".into(),
                    op_type: "Conv".into(),
                    domain: String::new(),
                    attribute: vec![
                        attr("epsilon", attribute_type::FLOAT, 0.0, 0),
                        attr("group", attribute_type::INT, 0.0, -1),
                        AttributeProto {
                            name: "pads".into(),
                            r#type: attribute_type::INTS,
                            ints: vec![1, 1, 1, 1],
                            ..Default::default()
                        },
                    ],
                }],
                initializer: vec![TensorProto::from_f32("w", &[2, 1], &[1.0, f32::NAN])],
                sparse_initializer: vec![],
                input: vec![ValueInfoProto::tensor_f32(
                    "x",
                    vec![Dim::Fixed(8), Dim::Symbolic("H".into()), Dim::Unknown],
                )],
                output: vec![ValueInfoProto { name: "y".into(), r#type: None }],
            }),
            metadata_props: vec![("hpsg.kind".into(), "policy".into())],
            training_info: vec![],
            functions: vec![("f".into(), vec![])],
        }
    }

    #[test]
    fn encode_decode_round_trip() {
        let m = sample();
        let bytes = m.encode();
        let back = ModelProto::decode(&bytes).unwrap();
        // NaN != NaN, so compare the weight bytes and the rest separately.
        assert_eq!(format!("{back:?}"), format!("{m:?}"));
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(ModelProto::decode(b"definitely not a protobuf").is_err());
        let bytes = sample().encode();
        assert!(ModelProto::decode(&bytes[..bytes.len() - 3]).is_err());
    }

    #[test]
    fn hostile_nesting_is_bounded() {
        // graph { node { attribute { g: graph { node { ... } } } } } nested past MAX_DEPTH.
        let mut g = GraphProto::default();
        for _ in 0..40 {
            let attr =
                AttributeProto { name: "body".into(), r#type: attribute_type::GRAPH, g: Some(g), ..Default::default() };
            g = GraphProto {
                node: vec![NodeProto { op_type: "If".into(), attribute: vec![attr], ..Default::default() }],
                ..Default::default()
            };
        }
        let m = ModelProto { graph: Some(g), ..Default::default() };
        let err = ModelProto::decode(&m.encode()).unwrap_err();
        assert!(err.reason.contains("nesting"), "{err}");
    }

    #[test]
    fn data_type_names() {
        assert_eq!(data_type::name(1), "FLOAT");
        assert_eq!(data_type::name(7), "INT64");
        assert_eq!(data_type::name(99), "UNKNOWN(99)");
    }
}
