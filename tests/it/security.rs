//! Auth and exposure (issue 14 part 5): API keys over REST and gRPC with their SIGHUP reload, TLS on both
//! listeners, CORS, `/metrics` on its own address, and the debug routes only by their flag.

use crate::common;

use std::path::Path;
use std::time::Duration;

use common::*;
use pedcast::grpc::pb::predictor_client::PredictorClient;
use tonic::Code;

fn write_keys(path: &Path, keys: &[&str]) {
    std::fs::write(path, format!("# test keys\n\n{}\n", keys.join("\n"))).unwrap();
}

fn keyed_post(url: &str, key: Option<&str>) -> (u16, serde_json::Value, reqwest::header::HeaderMap) {
    let mut req = client().post(url).header("content-type", "application/json").body(synth(3, 1, 1, 2.5).to_string());
    if let Some(k) = key {
        req = req.bearer_auth(k);
    }
    let resp = req.send().expect("answered");
    let status = resp.status().as_u16();
    let headers = resp.headers().clone();
    (status, resp.json().expect("JSON"), headers)
}

#[test]
fn api_keys_guard_rest_but_not_the_probes_and_are_reloaded_on_sighup() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys");
    write_keys(&keys, &["k-one", "k-two"]);
    let server = Server::start(&["--api-keys-file", keys.to_str().unwrap()]);
    let url = server.url("/v1/predict");
    let (s, v, h) = keyed_post(&url, None);
    assert_error(s, &v, 401, "api_key_missing");
    assert_eq!(h["www-authenticate"], "Bearer realm=\"pedcast\"");
    let (s, v, _) = keyed_post(&url, Some("k-three"));
    assert_error(s, &v, 401, "api_key_unknown");
    assert_eq!(keyed_post(&url, Some("k-two")).0, 200);
    // models and metrics are behind the key too; probes, the spec and the page are not
    assert_eq!(get(&server.url("/v1/models")).0, 401);
    assert_eq!(get(&server.url("/metrics")).0, 401);
    for open in ["/healthz", "/readyz", "/openapi.yaml", "/"] {
        assert_eq!(get(&server.url(open)).0, 200, "{open}");
    }
    // SIGHUP: the new file is in force, the removed key is not
    write_keys(&keys, &["k-three"]);
    unsafe { libc::kill(server.pid(), libc::SIGHUP) };
    wait_for("the new key accepted", Duration::from_secs(10), || keyed_post(&url, Some("k-three")).0 == 200);
    assert_eq!(keyed_post(&url, Some("k-two")).0, 401);
    // A reload that cannot read the file keeps the keys in force, and the process up.
    std::fs::remove_file(&keys).unwrap();
    unsafe { libc::kill(server.pid(), libc::SIGHUP) };
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(keyed_post(&url, Some("k-three")).0, 200);
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

#[test]
fn api_keys_guard_the_grpc_predictor_but_not_health() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys");
    write_keys(&keys, &["grpc-key"]);
    let server = Server::start(&["--api-keys-file", keys.to_str().unwrap()]);
    let scene: pedcast::scene::PredictRequest = pedcast::wire::json::parse(synth(3, 1, 1, 2.5).to_string().as_bytes()).unwrap();
    let req = pedcast::grpc::from_core(&scene, "k");
    rt().block_on(async {
        let mut client = PredictorClient::connect(server.grpc.clone()).await.expect("connect");
        let refused = client.predict(req.clone()).await.unwrap_err();
        assert_eq!(refused.code(), Code::Unauthenticated, "{refused:?}");
        let mut wrong = tonic::Request::new(req.clone());
        wrong.metadata_mut().insert("authorization", "Bearer nope".parse().unwrap());
        assert_eq!(client.predict(wrong).await.unwrap_err().code(), Code::Unauthenticated);
        let mut right = tonic::Request::new(req);
        right.metadata_mut().insert("authorization", "Bearer grpc-key".parse().unwrap());
        assert_eq!(client.predict(right).await.expect("with the key").into_inner().request_id, "k");
        let channel = tonic::transport::Channel::from_shared(server.grpc.clone()).unwrap().connect().await.unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        let status = health.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await.expect("health is open");
        assert_eq!(status.into_inner().status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    });
    assert!(metric_with_key(&server, "grpc-key", "pedcast_auth_failures_total{transport=\"grpc\"}") >= 2.0);
}

fn metric_with_key(server: &Server, key: &str, prefix: &str) -> f64 {
    let text = client().get(server.url("/metrics")).bearer_auth(key).send().unwrap().text().unwrap();
    text.lines().filter(|l| l.starts_with(prefix)).filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok()).sum()
}

#[test]
fn tls_serves_rest_and_grpc_and_plain_text_is_not_answered() {
    let dir = tempfile::tempdir().unwrap();
    let rcgen::CertifiedKey { cert, signing_key } = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let (cert_path, key_path) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert_path, cert.pem()).unwrap();
    std::fs::write(&key_path, signing_key.serialize_pem()).unwrap();
    let server = Server::start(&["--tls-cert", cert_path.to_str().unwrap(), "--tls-key", key_path.to_str().unwrap()]);
    assert!(server.base.starts_with("https://") && server.grpc.starts_with("https://"), "{} {}", server.base, server.grpc);
    let port = server.base.rsplit(':').next().unwrap().to_string();
    let https = reqwest::blocking::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(cert.pem().as_bytes()).unwrap())
        .resolve("localhost", format!("127.0.0.1:{port}").parse().unwrap())
        .build()
        .unwrap();
    let resp = https.post(format!("https://localhost:{port}/v1/predict")).body(synth(3, 1, 1, 2.5).to_string()).send().expect("TLS answer");
    assert_eq!(resp.status(), 200);
    // Plain HTTP on the TLS port gets no HTTP answer.
    assert!(client().get(format!("http://127.0.0.1:{port}/healthz")).send().is_err());
    // `pedcast probe` (the image's HEALTHCHECK) speaks TLS with the server's certificate, from the flag or from
    // PEDCAST_TLS_CERT as a container has it; plain, or trusting another certificate, it reports not ready.
    let other = dir.path().join("other.pem");
    std::fs::write(&other, rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap().cert.pem()).unwrap();
    let probe = |envs: &[(&str, &std::path::Path)], args: &[&str]| {
        let out = std::process::Command::new(bin())
            .arg("probe")
            .args(["--http-addr", &format!("127.0.0.1:{port}")])
            .args(args)
            .envs(envs.iter().copied())
            .output()
            .unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    let (code, said) = probe(&[], &["--tls-cert", cert_path.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.starts_with(&format!("https://127.0.0.1:{port}/readyz: 200 ")), "{said}");
    assert_eq!(probe(&[("PEDCAST_TLS_CERT", &cert_path)], &[]).0, Some(0));
    let (code, said) = probe(&[], &[]);
    assert_eq!(code, Some(1), "{said}");
    let (code, said) = probe(&[("PEDCAST_TLS_CERT", &other)], &[]);
    assert_eq!(code, Some(1), "{said}");
    assert!(said.contains("not the one in --tls-cert"), "{said}");
    // gRPC over TLS with Python's grpcio (the fleet simulations' client): the health check, raw bytes.
    let grpc_port = server.grpc.rsplit(':').next().unwrap();
    let script = format!(
        "import grpc\nroot = open({cert:?}, 'rb').read()\nch = grpc.secure_channel('localhost:{grpc_port}', grpc.ssl_channel_credentials(root))\n\
         check = ch.unary_unary('/grpc.health.v1.Health/Check')\nprint(check(b'', timeout=10).hex())\n",
        cert = cert_path.to_str().unwrap()
    );
    let out = std::process::Command::new(root().join(".venv-examples/bin/python")).args(["-c", &script]).output().expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // HealthCheckResponse { status: SERVING (1) }
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "0801");
}

#[test]
fn metrics_can_move_to_their_own_address() {
    let server = Server::start(&["--metrics-addr", "127.0.0.1:0"]);
    let line = server.log_lines().into_iter().find(|l| l.contains("metrics on http://")).expect("the metrics address is logged");
    let url: String = line[line.find("http://").unwrap()..].chars().take_while(|c| !c.is_whitespace() && *c != '"').collect();
    let (status, text, _) = get(&url);
    assert_eq!(status, 200);
    assert!(text.contains("pedcast_connections_open"), "{text}");
    let (status, body, _) = get(&server.url("/metrics"));
    assert_error(status, &serde_json::from_str(&body).unwrap(), 404, "route_not_found");
}

#[test]
fn debug_routes_need_the_flag_and_not_the_environment() {
    // The environment variable of old no longer opens the route: set for the server's process only (this test
    // binary's own environment is every test's).
    let server = Server::start_with_env(&[], &[("PEDCAST_DEBUG_ROUTES", "true")]);
    let (status, body, _) = post(&server.url("/v1/debug/panic"), "{}");
    assert_error(status, &body, 404, "route_not_found");
    let help = std::process::Command::new(bin()).args(["serve", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(help.contains("--debug-routes") && help.contains("never in production"), "{help}");
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn cors_answers_preflights_for_allowed_origins_only() {
        let server = Local::start(&["--cors-origin", "https://ops.example.com,https://sim.example.com"]);
        let preflight = |origin: &str| {
            client()
                .request(reqwest::Method::OPTIONS, server.url("/v1/predict"))
                .header("origin", origin)
                .header("access-control-request-method", "POST")
                .header("access-control-request-headers", "content-type,authorization")
                .send()
                .unwrap()
        };
        let ok = preflight("https://sim.example.com");
        assert_eq!(ok.status(), 200);
        assert_eq!(ok.headers()["access-control-allow-origin"], "https://sim.example.com");
        assert!(ok.headers()["access-control-allow-methods"].to_str().unwrap().contains("POST"));
        let other = preflight("https://evil.example.net");
        assert!(other.headers().get("access-control-allow-origin").is_none());
        let resp = client().post(server.url("/v1/predict")).header("origin", "https://ops.example.com").body(synth(3, 1, 1, 2.5).to_string()).send().unwrap();
        assert_eq!(resp.status(), 200);
        assert_eq!(resp.headers()["access-control-allow-origin"], "https://ops.example.com");
        // Without the option, no CORS headers at all.
        let plain = shared();
        let resp = client().get(plain.url("/v1/models")).header("origin", "https://ops.example.com").send().unwrap();
        assert!(resp.headers().get("access-control-allow-origin").is_none());
    }
}
