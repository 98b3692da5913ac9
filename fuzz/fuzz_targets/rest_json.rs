//! A REST body, as `POST /v1/predict` and as `POST /v1/predict/batch` read it: `json::parse`, then the
//! predictor's validation (pedcast_fuzz::check_request).
#![no_main]

use libfuzzer_sys::fuzz_target;
use pedcast::scene::PredictRequest;
use pedcast::wire::BatchRequest;
use pedcast_fuzz::{check_error, check_request};

fuzz_target!(|data: &[u8]| {
    match pedcast::wire::json::parse::<PredictRequest>(data) {
        Ok(req) => {
            check_request(&req);
            // What the server parsed, written back, is a body it parses again.
            let again = serde_json::to_vec(&req).expect("a request serializes");
            pedcast::wire::json::parse::<PredictRequest>(&again).expect("a parsed request, serialized, parses again");
        }
        Err(e) => check_error(&e),
    }
    match pedcast::wire::json::parse::<BatchRequest>(data) {
        // Each scene on its own, as the batch route parses them.
        Ok(batch) => batch.scenes.iter().for_each(|raw| match pedcast::wire::json::parse::<PredictRequest>(raw.get().as_bytes()) {
            Ok(req) => check_request(&req),
            Err(e) => check_error(&e),
        }),
        Err(e) => check_error(&e),
    }
});
