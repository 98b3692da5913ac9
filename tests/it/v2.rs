//! The Open Inference Protocol (KServe V2) against the real server (ephemeral ports, real models, real ONNX
//! Runtime). The main test runs tests/v2/check.py from `.venv-v2` (make test creates it from
//! tests/v2/requirements.txt): the real tritonclient, HTTP and gRPC, lists, describes and runs every shipped model,
//! and every answer must equal onnxruntime's on the same file and tensors, bit for bit. The others send what
//! tritonclient cannot (byte counts that do not add up, nested data), and check that raw tensors share the
//! prediction places, the metrics and the keys with scenes.

use crate::common;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use pedcast::grpc::v2::pb::{self, grpc_inference_service_client::GrpcInferenceServiceClient};
use pedcast::grpc::v2::MODEL_INFER;
use serde_json::{json, Value};
use tonic::Code;

use common::{client, get, hold_a_place, metric, root, shared, shared_shipped, shipped_models, Local, Server};

fn python() -> PathBuf {
    let bin = root().join(".venv-v2/bin/python");
    assert!(bin.is_file(), "{} is missing: run `make test` (it creates .venv-v2 from tests/v2/requirements.txt)", bin.display());
    bin
}

fn host_port(url: &str) -> String {
    url.split("://").nth(1).unwrap_or(url).trim_end_matches('/').to_string()
}

/// linear's five inputs for one scene of `n` pedestrians, one vehicle and `s` samples, as V2 JSON inputs.
fn inputs(n: usize, s: usize) -> Vec<Value> {
    let ped: Vec<f32> = (0..n * 16).map(|i| (i % 16) as f32 * 0.2 + (i / 16) as f32).collect();
    vec![
        json!({"name": "ped_obs", "shape": [1, n, 8, 2], "datatype": "FP32", "data": ped}),
        json!({"name": "ped_mask", "shape": [1, n], "datatype": "FP32", "data": vec![1.0; n]}),
        json!({"name": "veh_obs", "shape": [1, 1, 8, 2], "datatype": "FP32", "data": vec![0.0; 16]}),
        json!({"name": "veh_mask", "shape": [1, 1, 8], "datatype": "FP32", "data": vec![0.0; 8]}),
        json!({"name": "noise", "shape": [1, s, n, 24], "datatype": "FP32", "data": vec![0.5; s * n * 24]}),
    ]
}

fn post_raw(url: &str, body: Vec<u8>, json_length: Option<usize>) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    let mut req = client().post(url).body(body);
    if let Some(l) = json_length {
        req = req.header("inference-header-content-length", l.to_string()).header("content-type", "application/octet-stream");
    }
    let resp = req.send().expect("request");
    (resp.status().as_u16(), resp.headers().clone(), resp.bytes().expect("body").to_vec())
}

fn error_of(body: &[u8]) -> String {
    let v: Value = serde_json::from_slice(body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(body)));
    let obj = v.as_object().expect("an object");
    assert_eq!(obj.len(), 1, "a V2 error is {{\"error\": message}}: {v}");
    obj["error"].as_str().expect("error is a string").to_string()
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

fn grpc_request(n: usize) -> pb::ModelInferRequest {
    // positions on a ramp, masks all ones (they must be 0 or 1), noise on the ramp too
    let tensor = |name: &str, shape: Vec<i64>| {
        let count: i64 = shape.iter().product();
        let value = |i: i64| if name.ends_with("mask") { 1.0f32 } else { (i % 16) as f32 * 0.1 };
        let bytes: Vec<u8> = (0..count).flat_map(|i| value(i).to_le_bytes()).collect();
        let t = pb::model_infer_request::InferInputTensor { name: name.into(), datatype: "FP32".into(), shape, ..Default::default() };
        (t, bytes::Bytes::from(bytes))
    };
    let n = n as i64;
    let (inputs, raw_input_contents): (Vec<_>, Vec<_>) = [
        tensor("ped_obs", vec![1, n, 8, 2]),
        tensor("ped_mask", vec![1, n]),
        tensor("veh_obs", vec![1, 1, 8, 2]),
        tensor("veh_mask", vec![1, 1, 8]),
        tensor("noise", vec![1, 2, n, 24]),
    ]
    .into_iter()
    .unzip();
    pb::ModelInferRequest { model_name: "linear".into(), inputs, raw_input_contents, ..Default::default() }
}

#[test]
fn raw_tensors_take_the_prediction_places_of_scenes() {
    let server = Server::start(&["--max-in-flight", "1", "--pool-size", "1"]);
    let rt = rt();
    let mut grpc = rt.block_on(GrpcInferenceServiceClient::connect(server.grpc.clone())).expect("connect");
    let ok = rt.block_on(grpc.model_infer(grpc_request(3))).expect("ModelInfer").into_inner();
    assert_eq!((ok.outputs[0].shape.clone(), ok.raw_output_contents[0].len()), (vec![1, 2, 3, 12, 2], 2 * 3 * 24 * 4));
    // an id longer than a request id may be is refused, naming the field
    let long = rt.block_on(grpc.model_infer(pb::ModelInferRequest { id: "x".repeat(129), ..grpc_request(3) })).expect_err("a 129-byte id");
    assert_eq!(long.code(), Code::InvalidArgument, "{long:?}");
    assert!(long.message().contains("id") && long.message().contains("128"), "{long:?}");
    let body = json!({"inputs": inputs(2, 2)}).to_string().into_bytes();
    let url = server.url("/v2/models/linear/infer");
    let busy = hold_a_place(&server);
    let started = Instant::now();
    let (s, h, answer) = post_raw(&url, body.clone(), None);
    assert!(started.elapsed() < Duration::from_secs(5), "refused at once");
    assert_eq!((s, h["retry-after"].to_str().unwrap()), (503, "1"));
    assert!(error_of(&answer).contains("at capacity"), "{}", error_of(&answer));
    let e = rt.block_on(grpc.model_infer(grpc_request(3))).expect_err("no place");
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    // the probes are not limited
    assert!(rt.block_on(grpc.server_ready(pb::ServerReadyRequest {})).unwrap().into_inner().ready);
    assert_eq!(get(&server.url("/v2/health/ready")).0, 200);
    drop(busy);
    common::wait_for("the place given back", Duration::from_secs(30), || post_raw(&url, body.clone(), None).0 == 200);
    let grpc_requests = |model: &str, status: &str| {
        metric(&server, &format!("pedcast_requests_total{{route=\"{}\",model=\"{model}\",status=\"{status}\",transport=\"grpc\"}}", MODEL_INFER))
    };
    assert!(grpc_requests("linear", "Ok") >= 1.0);
    assert!(grpc_requests("none", "ResourceExhausted") >= 1.0);
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn tritonclient_lists_describes_and_runs_every_shipped_model_as_onnxruntime_does() {
        let server = shared_shipped();
        let started = Instant::now();
        let out = Command::new(python())
            .arg(root().join("tests/v2/check.py"))
            .args(["--http", &host_port(&server.base), "--grpc", &host_port(&server.grpc), "--models"])
            .arg(root().join("models"))
            .output()
            .expect("run tests/v2/check.py");
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        eprintln!("{stdout}{stderr}tests/v2/check.py: {:.1} s", started.elapsed().as_secs_f64());
        assert!(out.status.success(), "tritonclient against pedcast failed:\n{stdout}\n{stderr}");
        let models = shipped_models();
        for m in &models {
            assert!(stdout.lines().any(|l| l.starts_with(&format!("{m}: ")) && l.contains("equal to onnxruntime")), "{m} was not checked:\n{stdout}");
        }
        let last: Value = serde_json::from_str(stdout.lines().last().unwrap_or_default()).expect("a JSON summary last");
        assert_eq!(last, json!({"models": models.len(), "runs": 6 * models.len(), "equal": true}));
    }

    #[test]
    fn rest_bodies_tritonclient_cannot_send_are_answered_in_the_protocols_words() {
        let server = shared();
        let url = server.url("/v2/models/linear/infer");
        // nested data is row-major like flat data: the same answer
        let flat = json!({"inputs": inputs(2, 3), "outputs": [{"name": "pred"}]});
        let mut nested = flat.clone();
        nested["inputs"][0]["data"] = json!(flat["inputs"][0]["data"].as_array().unwrap().chunks(2).map(|c| c.to_vec()).collect::<Vec<_>>());
        let (s1, _, a) = post_raw(&url, flat.to_string().into_bytes(), None);
        let (s2, _, b) = post_raw(&url, nested.to_string().into_bytes(), None);
        assert_eq!((s1, s2), (200, 200), "{}", String::from_utf8_lossy(&b));
        let (a, b): (Value, Value) = (serde_json::from_slice(&a).unwrap(), serde_json::from_slice(&b).unwrap());
        assert_eq!(a["outputs"], b["outputs"]);
        assert_eq!(a["outputs"][0]["shape"], json!([1, 3, 2, 12, 2]));
        assert_eq!(a["outputs"][0]["data"].as_array().unwrap().len(), 3 * 2 * 24);

        // binary tensors whose byte counts do not add up
        let binary = |size_of_noise: usize, extra: usize| {
            let mut header = json!({"inputs": inputs(1, 1), "parameters": {"binary_data_output": true}});
            header["inputs"][4] = json!({"name": "noise", "shape": [1, 1, 1, 24], "datatype": "FP32", "parameters": {"binary_data_size": size_of_noise}});
            let mut body = header.to_string().into_bytes();
            let len = body.len();
            body.extend(vec![0u8; size_of_noise + extra]);
            (body, len)
        };
        let (body, len) = binary(96, 0);
        let (s, h, answer) = post_raw(&url, body, Some(len));
        assert_eq!(s, 200, "{}", String::from_utf8_lossy(&answer));
        let header_len: usize = h["inference-header-content-length"].to_str().unwrap().parse().unwrap();
        let head: Value = serde_json::from_slice(&answer[..header_len]).unwrap();
        assert_eq!(head["outputs"][0]["parameters"]["binary_data_size"], 24 * 4);
        assert_eq!(answer.len() - header_len, 24 * 4);
        let (body, len) = binary(92, 0);
        let (s, _, answer) = post_raw(&url, body, Some(len));
        assert_eq!((s, error_of(&answer).as_str()), (400, "input noise: has 92 bytes; its shape [1, 1, 1, 24] needs 96 (FP32, 4 bytes each, little-endian)"));
        let (body, len) = binary(96, 4);
        let (s, _, answer) = post_raw(&url, body, Some(len));
        assert_eq!(s, 400);
        assert!(error_of(&answer).contains("4 binary bytes after the tensors"), "{}", error_of(&answer));
        let (body, _) = binary(96, 0);
        let n = body.len();
        let (s, _, answer) = post_raw(&url, body, Some(n + 1));
        assert_eq!(s, 400);
        assert!(error_of(&answer).contains("more than the"), "{}", error_of(&answer));
        let (body, _) = binary(96, 0);
        let (s, _, answer) = post_raw(&url, body, None);
        assert_eq!(s, 400, "binary bytes without the header are not JSON");
        assert!(error_of(&answer).contains("not valid JSON"), "{}", error_of(&answer));

        // an id longer than a request id may be (every answer copies it)
        let long = json!({"id": "x".repeat(129), "inputs": inputs(1, 1)});
        let (s, _, answer) = post_raw(&url, long.to_string().into_bytes(), None);
        assert_eq!(s, 400);
        assert!(error_of(&answer).contains("id") && error_of(&answer).contains("more than the limit of 128"), "{}", error_of(&answer));

        // the request counts in the metrics like any other, under its route and model
        let ok = metric(&server, "pedcast_requests_total{route=\"/v2/models/{name}/infer\",model=\"linear\",status=\"200\",transport=\"http\"}");
        assert!(ok >= 3.0, "{ok}");
        let refused = metric(&server, "pedcast_requests_total{route=\"/v2/models/{name}/infer\",model=\"none\",status=\"400\",transport=\"http\"}");
        assert!(refused >= 4.0, "{refused}");
        assert!(metric(&server, "pedcast_inference_seconds_count{model=\"linear\"}") >= 3.0);
        // a route of the protocol that is not served is the native 404
        assert_eq!(get(&server.url("/v2/models/linear/config")).0, 404);
    }

    #[test]
    fn api_keys_guard_the_protocol_but_not_its_rest_health_probes() {
        let dir = tempfile::tempdir().unwrap();
        let keys = dir.path().join("keys");
        std::fs::write(&keys, "k-one\n").unwrap();
        let server = Local::start(&["--api-keys-file", keys.to_str().unwrap()]);
        for open in ["/v2/health/live", "/v2/health/ready"] {
            assert_eq!(get(&server.url(open)).0, 200, "{open}");
        }
        for keyed in ["/v2", "/v2/models/linear", "/v2/models/linear/ready"] {
            assert_eq!(get(&server.url(keyed)).0, 401, "{keyed}");
        }
        let with_key = client().get(server.url("/v2/models/linear")).header("authorization", "Bearer k-one").send().unwrap();
        assert_eq!(with_key.status(), 200);
        let rt = rt();
        let mut grpc = rt.block_on(GrpcInferenceServiceClient::connect(server.grpc.clone())).expect("connect");
        let e = rt.block_on(grpc.server_live(pb::ServerLiveRequest {})).expect_err("no key");
        assert_eq!(e.code(), Code::Unauthenticated);
        let mut req = tonic::Request::new(pb::ModelMetadataRequest { name: "linear".into(), version: String::new() });
        req.metadata_mut().insert("authorization", "Bearer k-one".parse().unwrap());
        let meta = rt.block_on(grpc.model_metadata(req)).expect("with the key").into_inner();
        assert_eq!(meta.inputs.len(), 5);
    }
}
