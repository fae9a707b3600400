//! Generates the ONNX protobuf messages (`hpsg_models::onnx::proto`) from the vendored
//! `proto/onnx.proto` with prost.
//!
//! `protox` parses the schema in pure Rust and hands prost-build a `FileDescriptorSet`, so
//! no `protoc` binary is needed (there is none on the developers' or CI's machines, and
//! prost-build would otherwise fail looking for one).
//!
//! Two adjustments, both to the generated code only (the `.proto` file stays as ONNX ships
//! it):
//! * Repeated numeric fields (`dims`, attribute `ints` and `floats`, ...) are written
//!   packed, as burn-onnx and this crate's former hand-written codec write them: the files
//!   this crate writes stay byte-identical to before (the shipped reference model is
//!   reproducible) and burn-onnx's files re-encode to the same bytes. Every protobuf
//!   parser reads both forms of a repeated scalar (the protobuf spec requires it), so this
//!   changes no meaning; the official ONNX writer happens to use the unpacked form.
//! * Comments are not carried over: prost-build turns the schema's indented comment lines
//!   into Rust code blocks, which `cargo test` would then try to compile as doctests.

use prost_types::DescriptorProto;
use prost_types::field_descriptor_proto::{Label, Type};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo::rerun-if-changed=proto/onnx.proto");
    let mut descriptors = protox::compile(["onnx.proto"], ["proto"])?;
    for message in descriptors.file.iter_mut().flat_map(|f| f.message_type.iter_mut()) {
        pack_repeated_numbers(message);
    }
    prost_build::Config::new().disable_comments(["."]).compile_fds(descriptors)?;
    Ok(())
}

/// Marks every repeated numeric field of `message` and its nested messages `packed`.
fn pack_repeated_numbers(message: &mut DescriptorProto) {
    for field in &mut message.field {
        let numeric = !matches!(field.r#type(), Type::String | Type::Bytes | Type::Message | Type::Group);
        if field.label() == Label::Repeated && numeric {
            field.options.get_or_insert_with(Default::default).packed = Some(true);
        }
    }
    for nested in &mut message.nested_type {
        pack_repeated_numbers(nested);
    }
}
