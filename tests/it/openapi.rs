//! openapi.yaml and the router must agree: every route of the server is in the file and every path of the file
//! is a route. Response bodies are checked against the file's schemas in tests/it/api.rs.

use crate::common;

use serde_json::Value;

#[test]
fn every_route_is_documented_and_every_documented_path_is_served() {
    let doc = common::openapi();
    assert_eq!(doc["openapi"], "3.1.0");
    let paths = doc["paths"].as_object().expect("paths");
    for (method, path) in pedcast::http::ROUTES {
        let op = &paths.get(*path).unwrap_or_else(|| panic!("{path} is served but not in openapi.yaml"))[method.to_lowercase()];
        assert!(op.is_object(), "{method} {path} is served but not in openapi.yaml");
        assert!(op["responses"]["200"].is_object(), "{method} {path} documents no 200");
    }
    for (path, ops) in paths {
        for method in ops.as_object().unwrap().keys() {
            assert!(
                pedcast::http::ROUTES.iter().any(|(m, p)| p == path && m.eq_ignore_ascii_case(method)),
                "openapi.yaml documents {method} {path}, which the server does not serve"
            );
        }
    }
}

#[test]
fn every_error_code_of_the_core_is_in_the_error_schema() {
    let doc = common::openapi();
    let codes: Vec<&str> = doc["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]["enum"]
        .as_array()
        .expect("code enum")
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    // Every code the server can answer: the core's and the HTTP-only ones.
    let in_code: Vec<&str> = pedcast::error::PredictError::CODES.iter().chain(pedcast::http::ApiError::CODES).copied().collect();
    assert!(in_code.len() > 20, "{in_code:?}");
    for c in &in_code {
        assert!(codes.contains(c), "error code {c} is missing from openapi.yaml");
    }
    for c in &codes {
        assert!(in_code.contains(c), "openapi.yaml lists {c}, which the server never answers");
    }
}

/// Each code is documented under exactly one status (the one `http::status_of` gives its kind; tests that expect a
/// code check it through `common::assert_error`), but 405's, which no operation lists, and the Session RPC's.
#[test]
fn every_error_code_is_documented_under_one_status() {
    let doc = common::openapi();
    let all: Vec<String> = doc["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]["enum"]
        .as_array()
        .expect("code enum")
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    let mut listed: Vec<String> = Vec::new();
    for status in [400, 401, 404, 406, 408, 409, 413, 415, 422, 500, 503] {
        listed.extend(common::documented_codes(status).unwrap_or_else(|| panic!("no codes documented for {status}")));
    }
    listed.push("method_not_allowed".to_string());
    // The gRPC Session's own codes (the schema's description says so): no REST route answers them.
    listed.extend(
        ["session_protocol", "invalid_scene_id", "roster_mismatch", "too_many_session_scenes", "session_memory_exceeded", "session_expired", "session_idle"]
            .map(String::from),
    );
    let mut sorted = listed.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), listed.len(), "a code is listed under two statuses: {listed:?}");
    let mut want = all.clone();
    want.sort();
    assert_eq!(sorted, want, "the codes by status are not the Error schema's codes");
}

#[test]
fn every_skip_reason_is_in_the_skipped_schema() {
    let doc = common::openapi();
    let documented: Vec<&str> =
        doc["components"]["schemas"]["Skipped"]["properties"]["reason"]["enum"].as_array().expect("reason enum").iter().map(|v| v.as_str().unwrap()).collect();
    let served: Vec<&str> = pedcast::scene::SkipReason::ALL.iter().map(|r| r.code()).collect();
    assert_eq!(documented, served);
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    /// The request examples are what schemathesis starts its success paths from (tests/it/conformance.rs): each must fit
    /// its schema and be answered 200, and the ones made by `pedcast synth` must be what that command writes today.
    #[test]
    fn every_documented_request_example_is_accepted() {
        let doc = common::openapi();
        let server = common::shared();
        let mut seen = 0;
        for (path, request, answer) in [("/v1/predict", "PredictRequest", "Forecast"), ("/v1/predict/batch", "BatchRequest", "BatchResponse")] {
            let examples = doc["paths"][path]["post"]["requestBody"]["content"]["application/json"]["examples"]
                .as_object()
                .unwrap_or_else(|| panic!("{path} has no examples"));
            for (name, example) in examples {
                let value = &example["value"];
                common::assert_schema(value, request);
                let (status, body) = common::post_json(&server.url(path), value);
                assert_eq!(status, 200, "example {name} of {path}: {body}");
                common::assert_schema(&body, answer);
                if path == "/v1/predict/batch" {
                    for r in body["results"].as_array().unwrap() {
                        assert!(r["error"].is_null(), "example {name} of {path}: {r}");
                    }
                }
                if let Some(command) = example["summary"].as_str().and_then(|s| s.strip_prefix("pedcast synth ")) {
                    let out = std::process::Command::new(common::bin()).arg("synth").args(command.split_whitespace()).output().expect("pedcast synth");
                    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
                    let written: Value = serde_json::from_slice(&out.stdout).expect("synth writes JSON");
                    assert_eq!(value, &written, "example {name} is not what `pedcast synth {command}` writes");
                }
                seen += 1;
            }
        }
        assert!(seen >= 5, "{seen} examples");
    }
}
