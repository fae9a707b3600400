//! Every kind of broken model is refused at load with the rule it breaks and a message
//! naming the culprit. The broken models are made from the reference model with this
//! crate's own ONNX writer.

use std::path::Path;

use hpsg_models::contract::keys;
use hpsg_models::onnx::{decode, encode};
use hpsg_models::prelude::*;
use hpsg_models::proto::{
    AttributeProto, Dim, FunctionProto, ModelProto, NodeProto, StringStringEntryProto, TensorProto, TypeProto,
    ValueInfoProto, attribute_type,
};
use hpsg_models::reference::reference_model;

fn reference() -> ModelProto {
    reference_model(1, &ReferenceNetConfig::default()).unwrap()
}

/// Loads `model` as a policy and returns the refusal.
fn refuse(model: &ModelProto) -> ModelError {
    refuse_bytes(&encode(model), ModelKind::Policy)
}

fn refuse_bytes(bytes: &[u8], kind: ModelKind) -> ModelError {
    match Pipeline::from_bytes(bytes, Path::new("<memory:broken>"), kind, &RuntimeConfig::default()) {
        Ok(_) => panic!("a broken model was accepted"),
        Err(e) => e,
    }
}

/// Asserts the rule and that the message mentions every `needle`.
fn assert_refused(err: &ModelError, rule: Rule, needles: &[&str]) {
    assert_eq!(err.rule(), Some(rule), "wrong rule for: {err}");
    let msg = err.to_string();
    assert!(msg.contains(rule.id()), "message does not name the rule: {msg}");
    for n in needles {
        assert!(msg.contains(n), "message does not mention {n:?}: {msg}");
    }
    // The whole chain (what anyhow's `{:#}` prints) states the cause once.
    let mut chain = msg.clone();
    let mut source = std::error::Error::source(err);
    while let Some(s) = source {
        chain.push_str(&format!(": {s}"));
        source = s.source();
    }
    let cause = format!("(contract rule `{}`)", rule.id());
    assert_eq!(chain.matches(&cause).count(), 1, "the cause is repeated: {chain}");
}

fn set_meta(m: &mut ModelProto, key: &str, value: &str) {
    let entry = m.metadata_props.iter_mut().find(|e| e.key() == key).expect("key present");
    entry.value = Some(value.to_owned());
}

fn graph(m: &mut ModelProto) -> &mut hpsg_models::proto::GraphProto {
    m.graph.as_mut().unwrap()
}

fn set_dims(vi: &mut ValueInfoProto, dims: Vec<Dim>) {
    vi.r#type = Some(TypeProto::tensor(1, Some(&dims)));
}

fn fixed(d: &[i64]) -> Vec<Dim> {
    d.iter().map(|&v| Dim::Fixed(v)).collect()
}

#[test]
fn the_reference_model_is_accepted() {
    Pipeline::from_bytes(&encode(&reference()), Path::new("<ok>"), ModelKind::Policy, &RuntimeConfig::default())
        .unwrap();
}

#[test]
fn unreadable_file() {
    let err =
        Pipeline::load(Path::new("/nonexistent/model.onnx"), ModelKind::Policy, &RuntimeConfig::default()).unwrap_err();
    assert_refused(&err, Rule::FileReadable, &["/nonexistent/model.onnx"]);
}

#[test]
fn not_onnx_truncated_or_graphless() {
    assert_refused(
        &refuse_bytes(b"\x89PNG\r\n\x1a\n not a model", ModelKind::Policy),
        Rule::OnnxDecodable,
        &["protobuf"],
    );
    let bytes = encode(&reference());
    assert_refused(
        &refuse_bytes(&bytes[..bytes.len() / 2], ModelKind::Policy),
        Rule::OnnxDecodable,
        &["protobuf decode failed", "buffer underflow"],
    );
    let mut m = reference();
    m.graph = None;
    assert_refused(&refuse(&m), Rule::OnnxDecodable, &["no graph"]);
}

#[test]
fn missing_metadata() {
    let mut m = reference();
    m.metadata_props.clear();
    assert_refused(&refuse(&m), Rule::MetadataPresent, &[keys::CONTRACT_VERSION]);
    let mut m = reference();
    m.metadata_props.retain(|e| e.key() != keys::HEIGHT_STD);
    assert_refused(&refuse(&m), Rule::MetadataPresent, &[keys::HEIGHT_STD]);
}

#[test]
fn bad_metadata_values() {
    let mut m = reference();
    set_meta(&mut m, keys::CONTRACT_VERSION, "2");
    assert_refused(&refuse(&m), Rule::ContractVersion, &["2"]);
    let mut m = reference();
    m.metadata_props.push(StringStringEntryProto::new("hpsg.norm.colour_mean", "0.5,0.5,0.5"));
    assert_refused(&refuse(&m), Rule::MetadataKnownKeys, &["hpsg.norm.colour_mean"]);
    let mut m = reference();
    set_meta(&mut m, keys::OUTPUT_STRIDE, "eight");
    assert_refused(&refuse(&m), Rule::MetadataValid, &[keys::OUTPUT_STRIDE, "eight"]);
    let mut m = reference();
    set_meta(&mut m, keys::ROTATIONS, "16");
    assert_refused(&refuse(&m), Rule::Rotations, &[keys::ROTATIONS]);
    let mut m = reference();
    set_meta(&mut m, keys::PADDED_SIZE, "256");
    assert_refused(&refuse(&m), Rule::Geometry, &[keys::PADDED_SIZE]);
    let mut m = reference();
    set_meta(&mut m, keys::COLOR_STD, "0.229,0,0.225");
    assert_refused(&refuse(&m), Rule::Normalisation, &[keys::COLOR_STD]);
}

/// A `QuantizeLinear` of the graph input (dangling: the static check runs before ONNX
/// Runtime sees the graph), with a uint8 zero point when `int8_initializer`.
fn with_quantize_node(int8_initializer: bool) -> ModelProto {
    let mut m = reference();
    let input = graph(&mut m).input[0].name().to_owned();
    let g = graph(&mut m);
    g.initializer.push(TensorProto::from_f32("q_scale", &[], &[0.1]));
    let mut inputs = vec![input, "q_scale".to_owned()];
    if int8_initializer {
        let mut zero = TensorProto::from_f32("q_zero", &[], &[0.0]);
        zero.data_type = Some(hpsg_models::proto::data_type::UINT8);
        zero.float_data.clear();
        zero.raw_data = Some(vec![128]);
        g.initializer.push(zero);
        inputs.push("q_zero".to_owned());
    }
    g.node.push(NodeProto {
        op_type: Some("QuantizeLinear".to_owned()),
        name: Some("quantise_input".to_owned()),
        input: inputs,
        output: vec!["input_q".to_owned()],
        ..NodeProto::default()
    });
    m
}

#[test]
fn precision_must_match_the_graph() {
    // An fp32 graph declared int8.
    let mut m = reference();
    m.metadata_props.push(StringStringEntryProto::new(keys::PRECISION, "int8"));
    assert_refused(&refuse(&m), Rule::Precision, &[keys::PRECISION, "no quantisation operator"]);
    // A quantised graph declared fp32, or not declared at all (which means fp32).
    let mut m = with_quantize_node(true);
    m.metadata_props.push(StringStringEntryProto::new(keys::PRECISION, "fp32"));
    assert_refused(&refuse(&m), Rule::Precision, &["QuantizeLinear", "quantise_input", "fp32"]);
    let m = with_quantize_node(true);
    assert_refused(&refuse(&m), Rule::Precision, &["QuantizeLinear"]);
    // Declared int8 with quantisation operators but float weights only.
    let mut m = with_quantize_node(false);
    m.metadata_props.push(StringStringEntryProto::new(keys::PRECISION, "int8"));
    assert_refused(&refuse(&m), Rule::Precision, &["8-bit"]);
    // An unknown precision is a metadata error.
    let mut m = reference();
    m.metadata_props.push(StringStringEntryProto::new(keys::PRECISION, "fp16"));
    assert_refused(&refuse(&m), Rule::MetadataValid, &[keys::PRECISION, "fp16"]);
}

#[test]
fn kind_mismatch() {
    let cfg = ReferenceNetConfig { kind: ModelKind::Reward, ..ReferenceNetConfig::default() };
    let bytes = encode(&reference_model(1, &cfg).unwrap());
    assert_refused(&refuse_bytes(&bytes, ModelKind::Policy), Rule::Kind, &["reward", "policy"]);
    // ... and the same file loads fine as what it is.
    Pipeline::from_bytes(&bytes, Path::new("<rm>"), ModelKind::Reward, &RuntimeConfig::default()).unwrap();
}

#[test]
fn wrong_rank() {
    let mut m = reference();
    set_dims(&mut graph(&mut m).input[0], fixed(&[8, 4, 320]));
    assert_refused(&refuse(&m), Rule::Rank, &["input", "heightmaps", "rank 3"]);
    let mut m = reference();
    set_dims(&mut graph(&mut m).output[0], fixed(&[8, 40, 40]));
    assert_refused(&refuse(&m), Rule::Rank, &["output", "rank 3"]);
}

#[test]
fn wrong_channels() {
    let mut m = reference();
    set_dims(&mut graph(&mut m).input[0], fixed(&[8, 3, 320, 320]));
    assert_refused(&refuse(&m), Rule::Channels, &["input", "3 channels", "requires 4"]);
    let mut m = reference();
    set_dims(&mut graph(&mut m).output[0], fixed(&[8, 2, 40, 40]));
    assert_refused(&refuse(&m), Rule::Channels, &["output", "2 channels", "requires 1"]);
    // Metadata claiming a 3-channel input contradicts the contract's [8, 4, P, P].
    let mut m = reference();
    set_meta(&mut m, keys::INPUT_SHAPE, "8,3,320,320");
    assert_refused(&refuse(&m), Rule::Shape, &[keys::INPUT_SHAPE]);
}

#[test]
fn wrong_dimension() {
    let mut m = reference();
    set_dims(&mut graph(&mut m).input[0], fixed(&[8, 4, 224, 224]));
    assert_refused(&refuse(&m), Rule::Shape, &["axis 2", "224"]);
    let mut m = reference();
    set_dims(&mut graph(&mut m).input[0], fixed(&[1, 4, 320, 320]));
    assert_refused(&refuse(&m), Rule::Shape, &["axis 0"]);
}

#[test]
fn wrong_element_type_io_count_and_names() {
    let mut m = reference();
    graph(&mut m).input[0].r#type = Some(TypeProto::tensor(11, Some(&fixed(&[8, 4, 320, 320]))));
    assert_refused(&refuse(&m), Rule::ElementType, &["DOUBLE"]);
    let mut m = reference();
    graph(&mut m).input.push(ValueInfoProto::tensor_f32("extra", fixed(&[1])));
    assert_refused(&refuse(&m), Rule::SingleInputOutput, &["2 inputs", "extra"]);
    let mut m = reference();
    set_meta(&mut m, keys::INPUT_NAME, "rgbd");
    assert_refused(&refuse(&m), Rule::IoNames, &["heightmaps", "rgbd"]);
}

#[test]
fn nan_and_inf_weights() {
    let mut m = reference();
    let w = graph(&mut m).initializer.iter_mut().find(|t| t.name() == "trunk1.conv.weight").unwrap();
    w.raw_data.as_mut().unwrap()[40..44].copy_from_slice(&f32::NAN.to_le_bytes());
    assert_refused(&refuse(&m), Rule::FiniteWeights, &["trunk1.conv.weight", "NaN", "element 10"]);

    let mut m = reference();
    let var = graph(&mut m).initializer.iter_mut().find(|t| t.name() == "stem.bn.var").unwrap();
    let n = var.raw_data().len() / 4;
    var.float_data = vec![1.0; n];
    var.float_data[3] = f32::INFINITY;
    var.raw_data = None;
    assert_refused(&refuse(&m), Rule::FiniteWeights, &["stem.bn.var", "inf", "element 3"]);

    // A NaN hidden in a Constant node feeding the graph.
    let mut m = reference();
    let t = TensorProto::from_f32("c", &[2], &[0.0, f32::NAN]);
    graph(&mut m).node.insert(
        0,
        NodeProto {
            op_type: Some("Constant".into()),
            name: Some("hidden_constant".into()),
            output: vec!["unused_constant".into()],
            attribute: vec![AttributeProto {
                name: Some("value".into()),
                r#type: Some(attribute_type::TENSOR),
                t: Some(t),
                ..Default::default()
            }],
            ..Default::default()
        },
    );
    assert_refused(&refuse(&m), Rule::FiniteWeights, &["hidden_constant", "Constant"]);

    // A NaN in the default value of a model-local function's attribute.
    let mut m = reference();
    m.functions.push(FunctionProto {
        name: Some("helper".into()),
        attribute_proto: vec![AttributeProto {
            name: Some("alpha".into()),
            r#type: Some(attribute_type::TENSOR),
            t: Some(TensorProto::from_f32("alpha", &[1], &[f32::NAN])),
            ..Default::default()
        }],
        ..Default::default()
    });
    assert_refused(&refuse(&m), Rule::FiniteWeights, &["function `helper`", "alpha"]);

    // A NaN attribute (batch-norm epsilon).
    let mut m = reference();
    let bn = graph(&mut m).node.iter_mut().find(|n| n.op_type() == "BatchNormalization").unwrap();
    bn.attribute[0].f = Some(f32::NAN);
    assert_refused(&refuse(&m), Rule::FiniteWeights, &["epsilon"]);
}

#[test]
fn external_weights() {
    let mut m = reference();
    let w = graph(&mut m).initializer.iter_mut().find(|t| t.name() == "head.weight").unwrap();
    w.raw_data = None;
    w.data_location = Some(1);
    w.external_data = vec![StringStringEntryProto::new("location", "weights.bin")];
    assert_refused(&refuse(&m), Rule::EmbeddedWeights, &["head.weight", "external"]);
}

#[test]
fn graph_onnx_runtime_cannot_load() {
    let mut m = reference();
    graph(&mut m).node[0].op_type = Some("NotAnOperator".into());
    assert_refused(&refuse(&m), Rule::RuntimeLoad, &["NotAnOperator"]);
}

#[test]
fn graph_that_breaks_at_run_time() {
    // Input channels left symbolic, and the first convolution expects 3: nothing to see
    // statically, but the warm-up run on a [8, 4, P, P] batch fails.
    let mut m = reference();
    set_dims(
        &mut graph(&mut m).input[0],
        vec![Dim::Fixed(8), Dim::Symbolic("C".into()), Dim::Fixed(320), Dim::Fixed(320)],
    );
    let w = graph(&mut m).initializer.iter_mut().find(|t| t.name() == "stem.conv.weight").unwrap();
    w.dims[1] = 3;
    let raw = w.raw_data.as_mut().unwrap();
    raw.truncate(raw.len() / 4 * 3);
    assert_refused(&refuse(&m), Rule::RuntimeLoad, &["[8,4,P,P]"]);
}

#[test]
fn finite_weights_but_nan_outputs_are_caught_at_warm_up() {
    // Log(-Exp(x)): every weight finite, every output NaN.
    let mut m = reference();
    let g = graph(&mut m);
    let out = g.output[0].name().to_owned();
    for node in &mut g.node {
        for o in &mut node.output {
            if *o == out {
                *o = "q_before".into();
            }
        }
    }
    let node = |op: &str, input: &str, output: &str| NodeProto {
        op_type: Some(op.into()),
        input: vec![input.into()],
        output: vec![output.into()],
        name: Some(format!("nan_{op}")),
        ..Default::default()
    };
    g.node.push(node("Exp", "q_before", "q_exp"));
    g.node.push(node("Neg", "q_exp", "q_neg"));
    g.node.push(node("Log", "q_neg", &out));
    assert_refused(&refuse(&m), Rule::RuntimeFiniteOutputs, &["empty scene", "NaN", "not finite"]);
}

#[test]
fn output_stride_lie_is_caught_at_warm_up() {
    // The metadata claims stride 4 (output 80 x 80) but the graph has stride 8; the
    // output's spatial dims are left symbolic so only running the model can tell.
    let mut m = reference();
    set_meta(&mut m, keys::OUTPUT_STRIDE, "4");
    set_meta(&mut m, keys::OUTPUT_SHAPE, "8,1,80,80");
    set_dims(
        &mut graph(&mut m).output[0],
        vec![Dim::Fixed(8), Dim::Fixed(1), Dim::Symbolic("H".into()), Dim::Symbolic("W".into())],
    );
    assert_refused(&refuse(&m), Rule::RuntimeOutputShape, &["[8, 1, 40, 40]", "[8, 1, 80, 80]", "output_stride"]);
}

#[test]
fn inspect_reports_the_violation_without_failing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.onnx");
    let mut m = reference();
    graph(&mut m).initializer[0].raw_data.as_mut().unwrap()[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&path, encode(&m)).unwrap();
    let report = inspect(&path).unwrap();
    assert!(!report.accepted);
    let v = report.violation.as_ref().unwrap();
    assert_eq!(v.rule, Rule::FiniteWeights);
    assert!(report.contract.is_some(), "metadata still parsed and shown");
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(json["violation"]["rule"], "finite-weights");
    // Undecodable files are errors, not reports.
    std::fs::write(&path, b"garbage").unwrap();
    assert_eq!(inspect(&path).unwrap_err().rule(), Some(Rule::OnnxDecodable));
    // Round trip of the writer: decode(encode(m)) == m.
    let r = reference();
    assert_eq!(decode(&encode(&r)).unwrap(), r);
}
