//! Fields the old hand-written ONNX codec did not know (doc strings, `value_info`,
//! quantisation annotations, metadata on graphs and nodes, denotations, ...) survive
//! decode → encode, and re-stamping the contract; ONNX Runtime loads the annotated file
//! and computes exactly what it computes on the plain one.

use std::path::Path;

use hpsg_models::contract::{ModelContract, keys};
use hpsg_models::export::set_contract;
use hpsg_models::onnx::{decode, encode, metadata};
use hpsg_models::prelude::*;
use hpsg_models::proto::{
    Dim, ModelProto, StringStringEntryProto, TensorAnnotation, TypeProto, ValueInfoProto, data_type,
};
use hpsg_models::reference::reference_model;
use hpsg_models::synthetic::blocks_heightmap;

fn entry(k: &str, v: &str) -> StringStringEntryProto {
    StringStringEntryProto::new(k, v)
}

/// The reference model with one of everything the old codec dropped.
fn annotated() -> ModelProto {
    let mut m = reference_model(3, &ReferenceNetConfig::default()).unwrap();
    m.doc_string = Some("model doc".into());
    m.domain = Some("org.hpsg.test".into());
    m.model_version = Some(42);
    m.metadata_props.insert(0, entry("converter.note", "before hpsg.*"));
    let g = m.graph.as_mut().unwrap();
    g.doc_string = Some("graph doc".into());
    g.metadata_props.push(entry("graph.key", "graph value"));
    let first_out = g.node[0].output[0].clone();
    let mut vi = ValueInfoProto::tensor_f32(&first_out, vec![Dim::Fixed(8), Dim::Symbolic("C".into())]);
    vi.doc_string = Some("an intermediate value".into());
    vi.metadata_props.push(entry("vi.key", "vi value"));
    vi.r#type = Some(TypeProto { denotation: Some("TENSOR".into()), ..TypeProto::tensor(data_type::FLOAT, None) });
    g.value_info.push(vi);
    g.quantization_annotation.push(TensorAnnotation {
        tensor_name: Some(first_out),
        quant_parameter_tensor_names: vec![entry("SCALE_TENSOR", "none")],
    });
    g.node[0].doc_string = Some("node doc".into());
    g.node[0].metadata_props.push(entry("node.key", "node value"));
    g.node[0].attribute[0].doc_string = Some("attribute doc".into());
    g.initializer[0].doc_string = Some("weight doc".into());
    g.initializer[0].metadata_props.push(entry("tensor.key", "tensor value"));
    g.input[0].doc_string = Some("input doc".into());
    m
}

#[test]
fn unknown_to_the_old_codec_fields_survive_the_round_trip() {
    let m = annotated();
    let back = decode(&encode(&m)).unwrap();
    assert_eq!(back, m);
    let g = back.graph.as_ref().unwrap();
    assert_eq!((back.doc_string(), g.doc_string(), g.node[0].doc_string()), ("model doc", "graph doc", "node doc"));
    assert_eq!(g.value_info.len(), 1);
    assert_eq!(g.value_info[0].r#type.as_ref().unwrap().denotation(), "TENSOR");
    assert_eq!(g.quantization_annotation[0].quant_parameter_tensor_names[0].key(), "SCALE_TENSOR");
    assert_eq!(g.initializer[0].metadata_props[0].value(), "tensor value");
}

#[test]
fn restamping_the_contract_keeps_them_too() {
    let m = annotated();
    let old = ModelContract::from_metadata(&metadata(&m)).unwrap();
    let mut new = old.clone();
    new.provenance.step = 1234;
    new.provenance.run_id = "restamped".into();
    let mut stamped = decode(&encode(&m)).unwrap();
    set_contract(&mut stamped, &new);
    let reread = decode(&encode(&stamped)).unwrap();
    assert_eq!(ModelContract::from_metadata(&metadata(&reread)).unwrap(), new);
    // The foreign key is still first; everything outside hpsg.* is untouched.
    assert_eq!(metadata(&reread)[0], ("converter.note".to_owned(), "before hpsg.*".to_owned()));
    let strip = |m: &ModelProto| {
        let mut m = m.clone();
        m.metadata_props.retain(|e| !e.key().starts_with(keys::PREFIX));
        m
    };
    assert_eq!(strip(&reread), strip(&m));
}

#[test]
fn fields_appended_by_another_writer_are_read_and_kept() {
    // Protobuf merges concatenated messages: append `ModelProto.doc_string` (field 6) and a
    // `metadata_props` entry (field 14) as raw bytes, as a tool we never saw might write them.
    let mut bytes = encode(&reference_model(3, &ReferenceNetConfig::default()).unwrap());
    let doc = b"written elsewhere";
    bytes.extend([6 << 3 | 2, doc.len() as u8]);
    bytes.extend(doc);
    let entry = [&[1 << 3 | 2, 1, b'k'][..], &[2 << 3 | 2, 1, b'v']].concat();
    bytes.extend([14 << 3 | 2, entry.len() as u8]);
    bytes.extend(&entry);
    let m = decode(&bytes).unwrap();
    assert_eq!(m.doc_string(), "written elsewhere");
    assert_eq!(metadata(&m).last().unwrap(), &("k".to_owned(), "v".to_owned()));
    assert_eq!(decode(&encode(&m)).unwrap(), m);
}

#[test]
fn onnx_runtime_loads_the_annotated_model_and_computes_the_same() {
    let plain = encode(&reference_model(3, &ReferenceNetConfig::default()).unwrap());
    let annotated = encode(&annotated());
    let hm = blocks_heightmap(224, 10, 3);
    let q = |bytes: &[u8]| {
        let mut p = Pipeline::from_bytes(bytes, Path::new("<mem>"), ModelKind::Policy, &RuntimeConfig::default())
            .expect("loads");
        p.infer(&hm).unwrap().as_slice().iter().map(|v| v.to_bits()).collect::<Vec<u32>>()
    };
    let (a, b) = (q(&plain), q(&annotated));
    assert_eq!(a.len(), 8 * 224 * 224);
    assert!(a == b, "the annotations changed the output");
}
