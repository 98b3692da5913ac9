//! Hardening II: each attack of issue 14, repeated against the real server on loopback with bounded loops, and
//! what must hold meanwhile: the server stays up, a well-behaved client's typical requests keep a p99 within
//! `SLOWDOWN` × their p99 alone (measured in the same run, just before the attack), memory stays within its budget,
//! nothing is lost across a drain, and the gauges come back to 0.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::time::{Duration, Instant};

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient};
use serde_json::{json, Value};

/// How much slower a well-behaved client's p99 may get while an attack runs than it was alone, in the same run: a
/// ratio, so that a machine busy with other work (a parallel build) slows both alike and fails neither.
const SLOWDOWN: u32 = 5;
/// The p99 alone is taken as at least this: a few milliseconds alone are mostly scheduling noise, and five times
/// noise would fail a server that is not slowed at all.
const P99_FLOOR: Duration = Duration::from_millis(20);

/// The tests that compare a p99 beside an attack with one alone run by themselves: another test of this file
/// starting or ending between the two measurements (they run in parallel, on a 2-core machine) moved the ratio
/// past `SLOWDOWN` once in `make test` (123 ms against 22 ms alone) where the test alone passed three times.
static EXCLUSIVE: RwLock<()> = RwLock::new(());

fn alone_in_this_file() -> RwLockWriteGuard<'static, ()> {
    EXCLUSIVE.write().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn beside_the_others() -> RwLockReadGuard<'static, ()> {
    EXCLUSIVE.read().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn assert_not_slowed(attacked: Duration, alone: Duration) {
    let limit = alone.max(P99_FLOOR) * SLOWDOWN;
    assert!(attacked <= limit, "p99 {attacked:?} beside the attack, {alone:?} alone: over {SLOWDOWN} × (limit {limit:?})");
}

fn addr(server: &Server) -> String {
    server.base.trim_start_matches("http://").to_string()
}

/// Lets this test process open as many sockets as its hard limit allows (the attacks open over a thousand).
fn raise_own_file_limit() {
    assert!(pedcast::serve::conn::raise_file_limit() >= 4096, "these tests need an open-file hard limit of at least 4096");
}

/// Typical scenes, one after another on one keep-alive client, for `span`: every answer must be a 200.
fn typical_latencies(url: &str, span: Duration) -> Vec<Duration> {
    let http = client();
    let body = synth(12, 6, 1, 2.5).to_string();
    let started = Instant::now();
    let mut took = Vec::new();
    while started.elapsed() < span {
        let t = Instant::now();
        let resp = http.post(url).header("content-type", "application/json").body(body.clone()).send().expect("answered");
        assert_eq!(resp.status(), 200, "{:?}", resp.text());
        took.push(t.elapsed());
    }
    took
}

fn p99(mut took: Vec<Duration>) -> Duration {
    assert!(took.len() >= 20, "only {} requests", took.len());
    took.sort();
    took[(took.len() * 99).div_ceil(100) - 1]
}

/// Peak RSS of `pid` while `work` runs, sampled every 20 ms.
fn peak_rss_during<T: Send>(pid: i32, work: impl FnOnce() -> T + Send) -> (T, f64) {
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        let sampler = s.spawn(|| {
            let mut peak: f64 = 0.0;
            while !done.load(Ordering::Relaxed) {
                peak = peak.max(rss_mb(pid));
                std::thread::sleep(Duration::from_millis(20));
            }
            peak
        });
        let out = work();
        done.store(true, Ordering::Relaxed);
        (out, sampler.join().unwrap())
    })
}

fn gauges_back_to_zero(server: &Server) {
    let show = || {
        let (_, text, _) = get(&server.url("/metrics"));
        text.lines().filter(|l| l.starts_with("pedcast_requests_in_flight") || l.starts_with("pedcast_connections_open")).collect::<Vec<_>>().join("; ")
    };
    eprintln!("gauges after the attack: {}", show());
    // The metrics scrape itself is the one HTTP request in flight left.
    wait_for("the in-flight gauges back to 0", Duration::from_secs(20), || metric(server, "pedcast_requests_in_flight") <= 1.0);
    // The metrics scrape itself is the one connection left.
    wait_for("the connections gauge back to at most 1", Duration::from_secs(20), || metric(server, "pedcast_connections_open{transport=\"http\"}") <= 1.0);
}

/// Keeps `n` connections uploading a 100 kB body at one byte every 500 ms, reconnecting each one the server cuts
/// off, until `stop`. Returns how many were cut off.
fn slow_uploads(addr: &str, n: usize, stop: &AtomicBool) -> usize {
    let open = |addr: &str| {
        let mut s = TcpStream::connect(addr).expect("connect");
        s.write_all(b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100000\r\n\r\n{").unwrap();
        s
    };
    let mut conns: Vec<TcpStream> = (0..n).map(|_| open(addr)).collect();
    let mut cut = 0;
    while !stop.load(Ordering::Relaxed) {
        for c in conns.iter_mut() {
            if c.write_all(b" ").is_err() {
                cut += 1;
                *c = open(addr);
            }
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    cut
}

#[test]
fn five_hundred_slow_uploads_neither_starve_nor_slow_complete_requests() {
    let _turn = alone_in_this_file();
    raise_own_file_limit();
    let server = Server::start(&[]);
    let idle = rss_mb(server.pid());
    let stop = AtomicBool::new(false);
    let (target, url) = (addr(&server), server.url("/v1/predict"));
    let alone = p99(typical_latencies(&url, Duration::from_secs(3)));
    let ((took, cut), peak) = peak_rss_during(server.pid(), || {
        std::thread::scope(|s| {
            let attacker = s.spawn(|| slow_uploads(&target, 500, &stop));
            std::thread::sleep(Duration::from_secs(1));
            let took = typical_latencies(&url, Duration::from_secs(8));
            stop.store(true, Ordering::Relaxed);
            (took, attacker.join().unwrap())
        })
    });
    let n = took.len();
    let p = p99(took);
    eprintln!(
        "{n} typical requests beside 500 slow uploads: p99 {p:?} (alone, just before: {alone:?}); {cut} uploads cut off; RSS {idle:.0} → peak {peak:.0} MB"
    );
    assert_not_slowed(p, alone);
    assert!(cut >= 500, "the slow uploads were not cut off ({cut})");
    assert!(peak - idle < 200.0, "RSS grew from {idle:.0} to {peak:.0} MB");
    assert!(metric(&server, "pedcast_rejected_total{reason=\"slow_body\"}") >= 500.0);
    gauges_back_to_zero(&server);
}

#[test]
fn a_thousand_idle_sockets_and_slow_headers_are_closed_without_blocking_anyone() {
    let _turn = alone_in_this_file();
    raise_own_file_limit();
    let server = Server::start(&["--header-timeout-s", "3", "--idle-timeout-s", "4"]);
    let alone = p99(typical_latencies(&server.url("/v1/predict"), Duration::from_secs(2)));
    let opened = Instant::now();
    let mut idle: Vec<TcpStream> = (0..1100).map(|_| TcpStream::connect(addr(&server)).expect("connect")).collect();
    // And a hundred that send their headers a byte at a time.
    let mut trickling: Vec<TcpStream> = (0..100).map(|_| TcpStream::connect(addr(&server)).expect("connect")).collect();
    let stop = AtomicBool::new(false);
    let took = std::thread::scope(|s| {
        s.spawn(|| {
            while !stop.load(Ordering::Relaxed) {
                for t in trickling.iter_mut() {
                    let _ = t.write_all(b"G");
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        let took = typical_latencies(&server.url("/v1/predict"), Duration::from_secs(2));
        stop.store(true, Ordering::Relaxed);
        took
    });
    let p = p99(took);
    eprintln!("typical requests beside 1,200 idle or trickling sockets: p99 {p:?} (alone, just before: {alone:?})");
    assert_not_slowed(p, alone);
    // Every one of them is closed by the server after the header timeout (EOF or reset, not a timeout here).
    for s in &mut idle {
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut buf = [0u8; 64];
        match s.read(&mut buf) {
            Ok(0) => {}
            Ok(n) => panic!("an idle socket got {n} bytes"),
            Err(e) => assert_eq!(e.kind(), std::io::ErrorKind::ConnectionReset, "{e}"),
        }
    }
    let closed_after = opened.elapsed();
    assert!(closed_after < Duration::from_secs(10), "closed after {closed_after:?}");
    wait_for("1,200 connections closed for the header timeout", Duration::from_secs(10), || {
        metric(&server, "pedcast_connections_closed_total{transport=\"http\",reason=\"header_timeout\"}") >= 1200.0
    });
    // A keep-alive connection that goes quiet after an answer is closed after the idle timeout.
    let mut kept = TcpStream::connect(addr(&server)).unwrap();
    kept.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let t = Instant::now();
    let mut seen = Vec::new();
    kept.set_read_timeout(Some(Duration::from_secs(15))).unwrap();
    let _ = kept.read_to_end(&mut seen);
    assert!(String::from_utf8_lossy(&seen).starts_with("HTTP/1.1 200"), "{}", String::from_utf8_lossy(&seen));
    assert!((3.5..8.0).contains(&t.elapsed().as_secs_f64()), "idle keep-alive closed after {:?}", t.elapsed());
    gauges_back_to_zero(&server);
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

fn grpc_request(scene: &Value, request_id: &str) -> pb::PredictRequest {
    let req: pedcast::scene::PredictRequest = pedcast::json::parse(scene.to_string().as_bytes()).expect("scene parses");
    pedcast::grpc::from_core(&req, request_id)
}

#[test]
fn three_hundred_concurrent_large_grpc_calls_share_the_places_and_the_receive_budget() {
    let _turn = beside_the_others();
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
    let _turn = beside_the_others();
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
    wait_for("the stream ended", Duration::from_secs(15), || metric(&server, "pedcast_rejected_total{reason=\"stream_not_read\"}") == 1.0);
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
    let _turn = beside_the_others();
    for delay in ["1", "2"] {
        let mut server = Server::start(&["--drain-delay-s", delay]);
        let report = drain_run(&server, 8);
        eprintln!("drain delay {delay} s: {report}");
        assert!(report["answered_after_signal"].as_u64().unwrap() > 0, "{report}");
        assert_eq!(report["lost"], json!(0), "{report}");
        assert!(server.wait_exit(Duration::from_secs(30)).expect("exited").success());
    }
}
