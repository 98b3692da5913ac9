//! openapi.yaml and the router must agree: every route of the server is in the file and every path of the file
//! is a route. Response bodies are checked against the file's schemas in tests/api.rs.

mod common;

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

#[test]
fn the_documented_request_example_is_accepted() {
    let doc = common::openapi();
    let example: &Value = &doc["paths"]["/v1/predict"]["post"]["requestBody"]["content"]["application/json"]["example"];
    common::assert_schema(example, "PredictRequest");
    let server = common::Server::start(&[]);
    let (status, body) = common::post_json(&server.url("/v1/predict"), example);
    assert_eq!(status, 200, "{body}");
    common::assert_schema(&body, "Forecast");
}

#[test]
fn every_skip_reason_is_in_the_skipped_schema() {
    let doc = common::openapi();
    let documented: Vec<&str> =
        doc["components"]["schemas"]["Skipped"]["properties"]["reason"]["enum"].as_array().expect("reason enum").iter().map(|v| v.as_str().unwrap()).collect();
    let served: Vec<&str> = pedcast::scene::SkipReason::ALL.iter().map(|r| r.code()).collect();
    assert_eq!(documented, served);
}
