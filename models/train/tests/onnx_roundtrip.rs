//! The ONNX codec of hpsg-models (prost, generated from the full ONNX schema) is lossless
//! on what burn-onnx writes: decode → encode → decode gives the same message, the bytes
//! keep every field of the original (compared schema-less, so a field the schema did not
//! know would show), ONNX Runtime computes bit-identical outputs on the re-encoded and the
//! contract-stamped files, and writing the contract metadata changes nothing else.

use burn::tensor::Device;
use hpsg_models::contract::{ModelContract, ModelKind, Provenance, RewardType, keys};
use hpsg_models::export::set_contract;
use hpsg_models::onnx::{decode, encode, metadata, validate_model};
use hpsg_models::proto::{ModelProto, StringStringEntryProto};
use hpsg_models::runtime::environment;
use hpsg_train::export::{burn_onnx_bytes, export_onnx, policy_contract, stamp_onnx};
use hpsg_train::net::QNetConfig;
use ort::session::Session;
use ort::value::Tensor;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn contract(step: u64) -> ModelContract {
    let provenance =
        Provenance { run_id: "roundtrip".into(), reward_type: RewardType::Binary, step, dataset_hash: "none".into() };
    policy_contract(&NET, provenance)
}

const NET: QNetConfig = QNetConfig { base_width: 4, output_stride: 8, trunk_depth: 2, batch_norm: true };

/// burn-onnx's file for a seeded network, as burn-onnx wrote it.
fn burn_export() -> (hpsg_train::net::QNet, Vec<u8>) {
    let net = NET.init(5, &Device::flex()).unwrap();
    let raw = burn_onnx_bytes(&net, contract(0).input_shape()).unwrap();
    (net, raw)
}

// ---------------------------------------------------------------------------------------
// A schema-less comparison of two protobuf encodings. Each field is read as (number,
// value); a length-delimited value keeps its bytes and, where they parse as one, its
// reading as a nested message. Two encodings match when, field number by field number (in
// any order of the numbers, in order within one number), their values match: varints
// equal, nested messages matching recursively, other bytes equal; and a repeated scalar
// written packed (one length-delimited run of varints: burn-onnx writes proto3-style) matches
// the same values written one by one (prost, from the proto2 schema, like the official
// ONNX writer). A field dropped or changed on the way, known to the schema or not, fails.

#[derive(Debug)]
enum Wire {
    Varint(u64),
    Fixed64(u64),
    Fixed32(u32),
    Len(Vec<u8>, Option<Vec<(u64, Wire)>>),
}

fn varint(buf: &[u8], at: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let b = *buf.get(*at)?;
        *at += 1;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

fn parse(buf: &[u8], depth: usize) -> Option<Vec<(u64, Wire)>> {
    let mut fields = Vec::new();
    let mut at = 0;
    while at < buf.len() {
        let key = varint(buf, &mut at)?;
        let (number, wire_type) = (key >> 3, key & 7);
        if number == 0 {
            return None;
        }
        let value = match wire_type {
            0 => Wire::Varint(varint(buf, &mut at)?),
            1 => {
                let b = buf.get(at..at + 8)?;
                at += 8;
                Wire::Fixed64(u64::from_le_bytes(b.try_into().ok()?))
            }
            2 => {
                let len = usize::try_from(varint(buf, &mut at)?).ok()?;
                let b = buf.get(at..at.checked_add(len)?)?;
                at += len;
                let nested = if depth < 64 && !b.is_empty() { parse(b, depth + 1) } else { None };
                Wire::Len(b.to_vec(), nested)
            }
            5 => {
                let b = buf.get(at..at + 4)?;
                at += 4;
                Wire::Fixed32(u32::from_le_bytes(b.try_into().ok()?))
            }
            _ => return None,
        };
        fields.push((number, value));
    }
    fields.sort_by_key(|(n, _)| *n); // stable: repeated fields keep their order
    Some(fields)
}

/// The values of a run of one field as varints, unpacking length-delimited (packed) runs.
fn as_varints(values: &[&Wire]) -> Option<Vec<u64>> {
    let mut out = Vec::new();
    for v in values {
        match v {
            Wire::Varint(x) => out.push(*x),
            Wire::Len(b, _) => {
                let mut at = 0;
                while at < b.len() {
                    out.push(varint(b, &mut at)?);
                }
            }
            _ => return None,
        }
    }
    Some(out)
}

fn same_value(a: &Wire, b: &Wire) -> bool {
    match (a, b) {
        (Wire::Len(_, Some(x)), Wire::Len(_, Some(y))) => same_message(x, y),
        (Wire::Len(x, _), Wire::Len(y, _)) => x == y,
        (Wire::Varint(x), Wire::Varint(y)) | (Wire::Fixed64(x), Wire::Fixed64(y)) => x == y,
        (Wire::Fixed32(x), Wire::Fixed32(y)) => x == y,
        _ => false,
    }
}

/// The values of field `n` of `m`, in order.
fn values(m: &[(u64, Wire)], n: u64) -> Vec<&Wire> {
    m.iter().filter(|(k, _)| *k == n).map(|(_, v)| v).collect()
}

fn same_message(a: &[(u64, Wire)], b: &[(u64, Wire)]) -> bool {
    let numbers = |m: &[(u64, Wire)]| m.iter().map(|(n, _)| *n).collect::<std::collections::BTreeSet<_>>();
    numbers(a) == numbers(b)
        && numbers(a).into_iter().all(|n| {
            let (x, y) = (values(a, n), values(b, n));
            let pairwise = x.len() == y.len() && x.iter().zip(&y).all(|(p, q)| same_value(p, q));
            let scalar = |v: &[&Wire]| v.iter().any(|w| matches!(w, Wire::Varint(_)));
            // Packed on one side, one by one on the other.
            pairwise || ((scalar(&x) || scalar(&y)) && as_varints(&x).is_some() && as_varints(&x) == as_varints(&y))
        })
}

fn same_encoding(a: &[u8], b: &[u8]) -> bool {
    same_message(&parse(a, 0).expect("valid protobuf"), &parse(b, 0).expect("valid protobuf"))
}

// ---------------------------------------------------------------------------------------

/// Runs `bytes` in ONNX Runtime (one thread) on `input` and returns the output values.
fn run_ort(bytes: &[u8], input: &[f32], shape: [usize; 4]) -> Vec<f32> {
    let env = environment(None).unwrap();
    let mut session = Session::builder(&env).unwrap().with_intra_threads(1).unwrap().commit_from_memory(bytes).unwrap();
    let x = Tensor::from_array((shape, input.to_vec())).unwrap();
    let outputs = session.run(ort::inputs![&x]).unwrap();
    outputs[0].try_extract_tensor::<f32>().unwrap().1.to_vec()
}

#[test]
fn burn_onnx_export_round_trips_losslessly() {
    let (_, raw) = burn_export();
    let model = decode(&raw).unwrap();
    let graph = model.graph.as_ref().unwrap();
    assert!(graph.node.len() >= 6 && graph.initializer.len() >= 6, "a real network: {} nodes", graph.node.len());

    let bytes = encode(&model);
    let back = decode(&bytes).unwrap();
    assert_eq!(back, model, "decode → encode → decode gives the same message");
    assert_eq!(encode(&back), bytes, "encoding is deterministic");
    // Nothing burn-onnx wrote was lost or altered, field by field, schema-less.
    assert!(same_encoding(&raw, &bytes), "a field of burn-onnx's file was lost or changed");
    eprintln!(
        "burn-onnx file: {} bytes, re-encoded: {} bytes, byte-identical: {}",
        raw.len(),
        bytes.len(),
        bytes == raw
    );
    // The comparison does catch a dropped field: the same file less its graph name.
    let mut renamed = model.clone();
    renamed.graph.as_mut().unwrap().name = None;
    assert!(!same_encoding(&raw, &encode(&renamed)));
    let mut annotated = model;
    annotated.doc_string = Some("x".into());
    assert!(!same_encoding(&raw, &encode(&annotated)));
}

#[test]
fn onnx_runtime_gives_bit_identical_outputs_on_the_reencoded_and_stamped_files() {
    let (net, raw) = burn_export();
    let reencoded = encode(&decode(&raw).unwrap());
    let stamped = stamp_onnx(&raw, &contract(0)).unwrap();
    // A second trace of the same net (another export) computes the same too.
    let exported = export_onnx(&net, &contract(0)).unwrap();
    assert_ne!(stamped, raw, "the stamped file differs (names, metadata)");

    let shape = contract(0).input_shape();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let input: Vec<f32> = (0..shape.iter().product::<usize>()).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let reference = run_ort(&raw, &input, shape);
    assert_eq!(reference.len(), contract(0).output_shape().iter().product::<usize>());
    assert!(reference.iter().any(|&v| v != 0.0) && reference.iter().all(|v| v.is_finite()));
    for (name, bytes) in [("re-encoded", &reencoded), ("stamped", &stamped), ("exported", &exported)] {
        let out = run_ort(bytes, &input, shape);
        let same = out.iter().zip(&reference).all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same && out.len() == reference.len(), "{name}: ONNX Runtime outputs differ from the original's");
    }
}

#[test]
fn contract_metadata_changes_nothing_else() {
    let (_, raw) = burn_export();
    let mut model = decode(&raw).unwrap();
    // Someone else's metadata, before and after ours.
    model.metadata_props.push(StringStringEntryProto::new("converter.note", "kept"));
    let original = model.clone();

    let mut stamped = model;
    set_contract(&mut stamped, &contract(7));
    let reread = decode(&encode(&stamped)).unwrap();
    assert_eq!(ModelContract::from_metadata(&metadata(&reread)).unwrap(), contract(7));
    assert!(metadata(&reread).contains(&("converter.note".into(), "kept".into())));
    let strip = |m: &ModelProto| {
        let mut m = m.clone();
        m.metadata_props.retain(|e| !e.key().starts_with(keys::PREFIX));
        m
    };
    assert_eq!(strip(&reread), original, "only hpsg.* metadata was added");

    // Re-stamping replaces the contract (no duplicate keys) and still keeps the rest.
    let mut restamped = reread;
    set_contract(&mut restamped, &contract(9));
    let entries = metadata(&restamped);
    assert_eq!(entries.iter().filter(|(k, _)| k == keys::CONTRACT_VERSION).count(), 1);
    assert_eq!(ModelContract::from_metadata(&entries).unwrap().provenance.step, 9);
    assert_eq!(strip(&restamped), original);
}

#[test]
fn the_stamped_export_differs_from_burn_onnx_only_in_names_producer_and_metadata() {
    let (_, raw) = burn_export();
    let stamped = decode(&stamp_onnx(&raw, &contract(3)).unwrap()).unwrap();
    assert_eq!(validate_model(&stamped, Some(ModelKind::Policy)).unwrap(), contract(3));
    let original = decode(&raw).unwrap();
    let graph = original.graph.as_ref().unwrap();
    let (old_in, old_out) = (graph.input[0].name().to_owned(), graph.output[0].name().to_owned());
    // Undo the stamp by hand: what is left must be burn-onnx's model exactly.
    let mut undone = stamped;
    undone.metadata_props.retain(|e| !e.key().starts_with(keys::PREFIX));
    undone.producer_name.clone_from(&original.producer_name);
    undone.producer_version.clone_from(&original.producer_version);
    let g = undone.graph.as_mut().unwrap();
    let rename = |n: &mut String| {
        if n == "heightmaps" {
            old_in.clone_into(n);
        } else if n == "q" {
            old_out.clone_into(n);
        }
    };
    for vi in g.input.iter_mut().chain(&mut g.output).chain(&mut g.value_info) {
        vi.name.iter_mut().for_each(rename);
    }
    for node in &mut g.node {
        node.input.iter_mut().chain(&mut node.output).for_each(rename);
    }
    assert_eq!(undone, original);
}
