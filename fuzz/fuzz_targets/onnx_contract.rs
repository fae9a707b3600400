//! Fuzz target: the ONNX model loader up to ONNX Runtime: the protobuf decode, every
//! static contract rule (metadata, signature, weights), and the pre- and post-processor
//! built from the contract — exactly what `Pipeline::load` runs before any native code
//! sees the bytes.
//!
//! Checked: no panic; an accepted model's contract is internally consistent and survives
//! its own metadata round trip.

#![no_main]

use hpsg_models::contract::ModelContract;
use hpsg_models::onnx;
use hpsg_models::postprocess::Postprocessor;
use hpsg_models::preprocess::Preprocessor;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let model = match onnx::decode(data) {
        Ok(m) => m,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return;
        }
    };
    let _ = onnx::summarize(&model);
    let contract = match onnx::validate_model(&model, None) {
        Ok(c) => c,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return;
        }
    };
    contract.check_consistency().expect("a validated contract is consistent");
    let again = ModelContract::from_metadata(&contract.to_metadata()).expect("its own metadata parses");
    assert_eq!(again, contract);
    let _ = Preprocessor::from_contract(&contract);
    let _ = Postprocessor::from_contract(&contract);
});
