//! Hardening II: each attack of issue 14, repeated against the real server on loopback with bounded loops, and
//! what must hold meanwhile: the server stays up, a well-behaved client's typical requests keep a p99 within
//! `SLOWDOWN` × their p99 alone (measured in the same run, just before the attack), memory stays within its budget,
//! nothing is lost across a drain, and the gauges come back to 0. The two that compare a p99 beside an attack with
//! one alone are in tests/alone, a binary that runs by itself.

use crate::common;

use std::time::Duration;

use common::attack::*;
use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient};
use serde_json::{json, Value};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

fn grpc_request(scene: &Value, request_id: &str) -> pb::PredictRequest {
    let req: pedcast::scene::PredictRequest = pedcast::wire::json::parse(scene.to_string().as_bytes()).expect("scene parses");
    pedcast::grpc::from_core(&req, request_id)
}

#[test]
fn three_hundred_concurrent_large_grpc_calls_share_the_places_and_the_receive_budget() {
    let server = Server::start(&["--max-in-flight", "16", "--max-receiving-bytes", "64000000"]);
    // Twelve seconds of history at 30 Hz: about 2 MB on the wire.
    let mut scene = pedcast::synth::scene(&pedcast::synth::SynthOptions {
        pedestrians: 150,
        vehicles: 40,
        seed: 3,
        hz: 30.0,
        history_s: 12.0,
        t0: 1000.0,
        num_samples: 20,
    });
    scene.model = Some("linear".into());
    let req = pedcast::grpc::from_core(&scene, "big");
    let size = prost::Message::encoded_len(&req);
    assert!(size > 1_500_000, "{size} bytes");
    let idle = rss_mb(server.pid());
    let grpc = server.grpc.clone();
    let (codes, peak) = peak_rss_during(server.pid(), || {
        rt().block_on(async {
            let mut calls = Vec::new();
            // Six connections, so that HTTP/2's own stream limit is not what bounds the calls.
            for _ in 0..6 {
                let client =
                    PredictorClient::connect(grpc.clone()).await.expect("connect").max_encoding_message_size(8 << 20).max_decoding_message_size(64 << 20);
                for _ in 0..50 {
                    let (mut client, req) = (client.clone(), req.clone());
                    calls.push(tokio::spawn(async move { client.predict(req).await.map(|_| ()).map_err(|s| s.code()) }));
                }
            }
            let mut codes = Vec::new();
            for call in calls {
                codes.push(call.await.unwrap().err());
            }
            codes
        })
    });
    let ok = codes.iter().filter(|c| c.is_none()).count();
    // Refused at once (places, receive budget), or cut off for arriving too slowly: 300 uploads of 2 MB share the
    // server's bandwidth, and those that fall behind the minimum rate are ended, as a slow upload is.
    let exhausted = codes.iter().filter(|c| matches!(c, Some(tonic::Code::ResourceExhausted | tonic::Code::DeadlineExceeded))).count();
    eprintln!("300 calls of {size} bytes: {ok} OK, {exhausted} RESOURCE_EXHAUSTED; RSS {idle:.0} → peak {peak:.0} MB");
    let mut others = std::collections::BTreeMap::new();
    for c in codes.iter().flatten() {
        *others.entry(format!("{c:?}")).or_insert(0) += 1;
    }
    assert_eq!(ok + exhausted, 300, "other codes: {others:?}");
    assert!(ok >= 16 && exhausted >= 1, "{ok} OK, {exhausted} refused");
    assert!(peak - idle < 400.0, "RSS grew from {idle:.0} to {peak:.0} MB");
    wait_for("the gRPC in-flight gauge back to 0", Duration::from_secs(20), || metric(&server, "pedcast_requests_in_flight{transport=\"grpc\"}") == 0.0);
}

#[test]
fn a_stream_whose_client_stops_reading_stops_being_served_and_is_ended() {
    let server = Server::start(&["--grpc-stream-window", "4", "--send-timeout-s", "3"]);
    let scene = synth(12, 6, 1, 2.5);
    let runtime = rt();
    // The answers are never read: the response stream is held, not polled.
    let (_client, _unread) = runtime.block_on(async {
        let mut client = PredictorClient::connect(server.grpc.clone()).await.expect("connect");
        let (tx, rx) = tokio::sync::mpsc::channel(1000);
        for i in 0..500 {
            tx.send(grpc_request(&scene, &format!("r{i}"))).await.unwrap();
        }
        let unread = client.predict_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.expect("stream opened");
        (client, unread)
    });
    let count = || metric(&server, "pedcast_requests_total{route=\"/pedcast.v1.Predictor/PredictStream\"");
    std::thread::sleep(Duration::from_secs(2));
    let served = count();
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(count(), served, "the stream kept taking requests its client does not read");
    wait_for("the stream ended", Duration::from_secs(15), || metric_if_any(&server, "pedcast_rejected_total{reason=\"stream_not_read\"}") == Some(1.0));
    wait_for("the gRPC in-flight gauge back to 0", Duration::from_secs(15), || metric(&server, "pedcast_requests_in_flight{transport=\"grpc\"}") == 0.0);
    eprintln!("an unread stream of 500 requests served {served} before it stopped");
    assert!((1.0..100.0).contains(&served), "{served}");
}

/// `scripts/drain-loss.py`: keep-alive clients across SIGTERM, as JSON.
fn drain_run(server: &Server, threads: usize) -> Value {
    let out = std::process::Command::new("python3")
        .arg(root().join("scripts/drain-loss.py"))
        .args(["--url", &server.url("/v1/predict"), "--pid", &server.pid().to_string(), "--threads", &threads.to_string(), "--signal-after-s", "1"])
        .output()
        .expect("python3 runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

#[test]
fn keep_alive_clients_lose_nothing_across_a_drain() {
    for delay in ["1", "2"] {
        let mut server = Server::start(&["--drain-delay-s", delay]);
        let report = drain_run(&server, 8);
        eprintln!("drain delay {delay} s: {report}");
        assert!(report["answered_after_signal"].as_u64().unwrap() > 0, "{report}");
        assert_eq!(report["lost"], json!(0), "{report}");
        assert!(server.wait_exit(Duration::from_secs(30)).expect("exited").success());
    }
}
