//! The gRPC client examples against a server started here: `examples/grpc_client.rs` and the load generator
//! `examples/grpc_load.rs` (both built by `cargo test`), and `examples/fleet_sim.py` (Python with grpcio from `.venv-examples`, which `make test` creates from
//! examples/requirements.txt; its stubs are the client library's, clients/python). Each client also survives the loss of its
//! server: SIGKILLed mid-run and replaced on the same port a second later, as a replica behind a load balancer.

use crate::common;

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::*;
use serde_json::Value;

fn python() -> PathBuf {
    let py = root().join(".venv-examples/bin/python");
    assert!(py.is_file(), "{} is missing: run `make test` (it creates .venv-examples from examples/requirements.txt)", py.display());
    py
}

#[test]
fn grpc_client_example_predicts_the_example_scene() {
    let server = Server::start(&[]);
    let out = Command::new(example("grpc_client"))
        .arg(root().join("examples/typical.json"))
        .args(["--addr", &server.grpc, "--model", "linear", "--seed", "7"])
        .output()
        .expect("run grpc_client");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("request grpc-client-1: model linear"), "{stdout}");
    assert!(stdout.contains("seed 7, 20 samples"), "{stdout}");
    assert!(stdout.contains("pedestrians: 12, skipped: 0"), "{stdout}");
    assert_eq!(stdout.lines().filter(|l| l.contains("observed 8/8") && l.trim_end().ends_with("samples 20")).count(), 12, "{stdout}");
    // an unknown model is a clear failure, not a crash
    let out =
        Command::new(example("grpc_client")).arg(root().join("examples/typical.json")).args(["--addr", &server.grpc, "--model", "nope"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("NotFound"), "{}", String::from_utf8_lossy(&out.stderr));
}

fn fleet_sim(target: &str, extra: &[&str]) -> Value {
    let out =
        Command::new(python()).arg(root().join("examples/fleet_sim.py")).args(["--target", target, "--json"]).args(extra).output().expect("run fleet_sim.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

#[test]
fn fleet_sim_keeps_one_stream_and_reports_its_rate() {
    let server = Server::start_shipped(&[]);
    let target = server.grpc.trim_start_matches("http://").to_string();
    let s = fleet_sim(&target, &["--scenes", "6", "--ticks", "12", "--pedestrians", "8", "--vehicles", "3"]);
    assert_eq!((s["ticks"].as_u64(), s["responses"].as_u64(), s["errors"].as_u64()), (Some(12), Some(72), Some(0)), "{s}");
    assert_eq!(s["pedestrians_predicted"].as_u64(), Some(72 * 8), "{s}");
    assert_eq!(s["extra_responses"].as_u64(), Some(0));
    // ListModels and a unary Predict through the same client library (pedcast_client)
    assert_eq!(s["models"], serde_json::json!(shipped_models()), "{s}");
    assert_eq!(s["warm_up"]["pedestrians"].as_u64(), Some(8), "{s}");
    assert_eq!(s["warm_up"]["samples"].as_u64(), Some(20), "{s}");
    assert_eq!(s["warm_up"]["model"], s["default_model"]);
    for k in ["ticks_per_s", "scene_ms_p50", "scene_ms_p99", "tick_ms_p50", "tick_ms_p99"] {
        assert!(s[k].as_f64().is_some_and(|v| v > 0.0), "{k}: {s}");
    }
    assert!(s["scene_ms_p50"].as_f64() <= s["scene_ms_p99"].as_f64());
    // bad requests are answered in place and the stream goes on
    let s = fleet_sim(&target, &["--scenes", "5", "--ticks", "6", "--bad-every", "4", "--model", "linear"]);
    assert_eq!((s["responses"].as_u64(), s["errors"].as_u64()), (Some(30), Some(7)), "{s}");
    assert_eq!(s["pedestrians_predicted"].as_u64(), Some(23 * 12), "{s}");
    // the server counted them as gRPC stream messages
    let (_, text, _) = get(&server.url("/metrics"));
    assert!(text.contains(r#"route="/pedcast.v1.Predictor/PredictStream",model="none",status="InvalidArgument",transport="grpc""#), "{text}");
}

#[test]
fn grpc_load_drives_both_modes_and_reports_percentiles() {
    let server = Server::start(&[]);
    for (mode, depth) in [("unary", "1"), ("stream", "3")] {
        let out = Command::new(example("grpc_load"))
            .args(["--addr", &server.grpc, "--scene"])
            .arg(root().join("examples/typical.json"))
            .args(["--mode", mode, "--depth", depth, "--concurrency", "2", "--duration", "1", "--warmup", "0.2", "--model", "linear", "--json"])
            .output()
            .expect("run grpc_load");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        let v: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
        assert_eq!(v["errors"], 0, "{v}");
        assert!(v["requests"].as_u64().unwrap() > 0, "{v}");
        let p = |k: &str| v[k].as_f64().unwrap();
        assert!(p("p50_ms") > 0.0 && p("p50_ms") <= p("p90_ms") && p("p90_ms") <= p("p99_ms") && p("p99_ms") <= p("max_ms"), "{v}");
        assert!((p("requests_per_s") - v["requests"].as_f64().unwrap()).abs() < 1.0, "1 s run: {v}");
    }
    // a scene the server refuses is reported before any timing
    let out = Command::new(example("grpc_load"))
        .args(["--addr", &server.grpc, "--scene"])
        .arg(root().join("examples/typical.json"))
        .args(["--model", "nope", "--duration", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("NotFound"), "{}", String::from_utf8_lossy(&out.stderr));
}

/// Runs `client` (given the gRPC port) against a server on a fixed port, SIGKILLs that server once it has answered
/// `route` 10 times (so mid-run, with requests outstanding), and starts another on the same port 1 s later, as a
/// replica lost behind a load balancer and its replacement. Returns the client's output once it exits; a client
/// still running after 90 s (one that waits forever for answers it dropped) is killed and fails the test.
fn across_a_replica_loss(route: &str, client: impl FnOnce(u16) -> Command) -> Output {
    let models = linear_only_models();
    let addr = format!("127.0.0.1:{}", free_port());
    let mut first = Server::start_at(&addr, models.path(), &[]);
    let port: u16 = addr.rsplit(':').next().unwrap().parse().unwrap();
    let mut child = client(port).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn the client");
    let answered = format!(r#"pedcast_requests_total{{route="{route}","#);
    wait_for("the client's first answers", Duration::from_secs(60), || metric_if_any(&first, &answered).is_some_and(|n| n >= 10.0));
    first.kill();
    std::thread::sleep(Duration::from_secs(1));
    let _second = Server::start_at(&addr, models.path(), &[]);
    let started = Instant::now();
    while child.try_wait().expect("try_wait").is_none() {
        if started.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("the client did not finish after the replica loss\n{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().expect("client output")
}

/// The client's JSON summary, after checking that it exited 0 with every request answered: none lost, at least
/// one resent on at least one fresh connection.
fn survived(out: &Output) -> Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}\n{stdout}\n{stderr}", out.status);
    let v: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}"));
    assert_eq!(v["lost"], 0, "{v}");
    assert!(v["retries"].as_u64().is_some_and(|n| n >= 1), "no request was resent: {v}");
    assert!(v["reconnects"].as_u64().is_some_and(|n| n >= 1), "no new connection: {v}");
    v
}

#[test]
fn grpc_load_survives_a_replica_loss_in_both_modes() {
    for (mode, depth, route) in [("unary", "1", "/pedcast.v1.Predictor/Predict"), ("stream", "3", "/pedcast.v1.Predictor/PredictStream")] {
        let out = across_a_replica_loss(route, |port| {
            let mut c = Command::new(example("grpc_load"));
            c.args(["--addr", &format!("http://127.0.0.1:{port}"), "--scene"]).arg(root().join("examples/typical.json")).args([
                "--mode",
                mode,
                "--depth",
                depth,
                "--concurrency",
                "2",
                "--duration",
                "6",
                "--warmup",
                "0",
                "--model",
                "linear",
                "--json",
            ]);
            c
        });
        let v = survived(&out);
        // what was resent got its answer: every request sent was answered, none failed
        assert_eq!(v["errors"], 0, "{mode}: {v}");
        assert_eq!(v["requests"], v["sent"], "{mode}: {v}");
        assert!(v["requests"].as_u64().unwrap() > 20, "{mode}: {v}");
    }
}

#[test]
fn fleet_sim_survives_a_replica_loss() {
    let out = across_a_replica_loss("/pedcast.v1.Predictor/PredictStream", |port| {
        let mut c = Command::new(python());
        c.arg(root().join("examples/fleet_sim.py")).args(["--target", &format!("127.0.0.1:{port}"), "--json"]).args([
            "--scenes",
            "4",
            "--ticks",
            "60",
            "--tick-every",
            "0.1",
            "--pedestrians",
            "6",
            "--vehicles",
            "2",
            "--model",
            "linear",
        ]);
        c
    });
    let s = survived(&out);
    // every scene of every tick was answered once, across the two servers
    assert_eq!((s["responses"].as_u64(), s["errors"].as_u64()), (Some(240), Some(0)), "{s}");
    assert_eq!(s["pedestrians_predicted"].as_u64(), Some(240 * 6), "{s}");
}

/// `--http2-max-connection-age-s`: a channel's connection is sent GOAWAY when it is too old and the client
/// reconnects (through a balancer, possibly to another replica). A tonic client sees the one call that races the
/// GOAWAY fail (`Cancelled: connection was not ready`): grpc_load sends it again, so nothing is lost.
#[test]
fn grpc_load_loses_nothing_when_connections_are_aged_out() {
    let server = Server::start(&["--http2-max-connection-age-s", "0.5"]);
    let out = Command::new(example("grpc_load"))
        .args(["--addr", &server.grpc, "--scene"])
        .arg(root().join("examples/typical.json"))
        .args(["--mode", "unary", "--concurrency", "2", "--duration", "3", "--warmup", "0", "--model", "linear", "--json"])
        .output()
        .expect("run grpc_load");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    let aged = metric(&server, r#"pedcast_connections_closed_total{transport="grpc",reason="max_age"}"#);
    eprintln!("{} answers, {} retries, {aged} connections aged out", v["requests"], v["retries"]);
    assert_eq!((v["errors"].as_u64(), v["lost"].as_u64()), (Some(0), Some(0)), "{v}");
    assert!(aged >= 2.0, "{aged} connections closed for their age in 3 s with a 0.5 s limit");
}
