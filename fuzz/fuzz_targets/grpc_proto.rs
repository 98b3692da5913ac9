//! A gRPC `PredictRequest` message: protobuf decoding, `grpc::to_core`, then the predictor's validation
//! (pedcast_fuzz::check_request). Bytes that do not decode are tonic's to refuse (INTERNAL) before pedcast sees them.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pedcast::grpc::pb;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    if let Ok(msg) = pb::PredictRequest::decode(data) {
        match pedcast::grpc::to_core(msg) {
            Ok(req) => pedcast_fuzz::check_request(&req),
            // what the wire refuses (a plan path of an odd count of numbers) is an error like the core's
            Err(e) => pedcast_fuzz::check_error(&e),
        }
    }
});
