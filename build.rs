//! Generates the gRPC code of `proto/pedcast/v1/predictor.proto` and of the Open Inference Protocol's
//! `proto/inference/v2/grpc_service.proto` into OUT_DIR (nothing generated is committed),
//! with the `protoc` of the protoc-bin-vendored crate, so that no system protobuf compiler is needed.
//! `google.rpc.Status` and the error details (proto/google/rpc/, error_details.proto copied from tonic-types 0.14.9)
//! map onto tonic-types' own types; the file descriptor set (the protos, their imports and their comments) is
//! written beside the code for the reflection service. It also passes the ONNX Runtime version
//! of `scripts/ort-version` to the code as `PEDCAST_ORT_VERSION`.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_path()?;
    let wkt = protoc_bin_vendored::include_path()?;
    let mut config = tonic_prost_build::Config::new();
    config.protoc_executable(protoc);
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("pedcast_descriptor.bin"))
        .extern_path(".google.rpc", "::tonic_types::pb")
        // error_details.proto only for the descriptor set (its code is tonic-types'): the reflection service then
        // describes the ErrorInfo, BadRequest and RetryInfo details of our errors, which grpcurl needs to print them.
        .compile_with_config(
            config,
            &[PathBuf::from("proto/pedcast/v1/predictor.proto"), PathBuf::from("proto/google/rpc/error_details.proto")],
            &[PathBuf::from("proto"), wkt],
        )?;
    // The Open Inference Protocol (KServe V2, proto/inference/v2/grpc_service.proto): its own package and descriptor
    // set, served beside pedcast.v1 (src/v2/grpc.rs).
    let mut config = tonic_prost_build::Config::new();
    config.protoc_executable(protoc_path()?);
    // Raw tensor contents as `bytes::Bytes`: decoded without a copy of each tensor.
    config.bytes([".inference.ModelInferRequest.raw_input_contents", ".inference.ModelInferResponse.raw_output_contents"]);
    tonic_prost_build::configure().file_descriptor_set_path(out.join("inference_descriptor.bin")).compile_with_config(
        config,
        &[PathBuf::from("proto/inference/v2/grpc_service.proto")],
        &[PathBuf::from("proto")],
    )?;
    println!("cargo:rerun-if-changed=proto");
    // The ONNX Runtime version is written once, in scripts/ort-version, for the build, the Makefile and the
    // install script alike.
    let ort_version = std::fs::read_to_string("scripts/ort-version")?;
    println!("cargo:rustc-env=PEDCAST_ORT_VERSION={}", ort_version.trim());
    println!("cargo:rerun-if-changed=scripts/ort-version");
    println!("cargo:rerun-if-env-changed=PROTOC");
    Ok(())
}

fn protoc_path() -> Result<PathBuf, Box<dyn std::error::Error>> {
    Ok(match std::env::var_os("PROTOC") {
        Some(p) => PathBuf::from(p),
        None => protoc_bin_vendored::protoc_bin_path()?,
    })
}
