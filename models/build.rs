//! Generates the ONNX protobuf messages (`hpsg_models::onnx::proto`) from the vendored
//! `proto/onnx.proto` with prost.
//!
//! `protox` parses the schema in pure Rust and hands prost-build a `FileDescriptorSet`, so
//! no `protoc` binary is needed (there is none on the developers' or CI's machines, and
//! prost-build would otherwise fail looking for one). Comments are not carried into the
//! generated code: prost-build turns the schema's indented comment lines into Rust code
//! blocks, which `cargo test` would then try to compile as doctests; `proto/onnx.proto` is
//! the documentation.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo::rerun-if-changed=proto/onnx.proto");
    let descriptors = protox::compile(["onnx.proto"], ["proto"])?;
    prost_build::Config::new().disable_comments(["."]).compile_fds(descriptors)?;
    Ok(())
}
