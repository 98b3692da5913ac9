//! What the attacks of issue 14 (tests/it/attacks.rs, tests/alone) measure with: a well-behaved client's p99 beside
//! an attack against its p99 alone, peak RSS, the slow uploads, and the gauges that must come back to 0.

use std::io::Write;
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::*;

/// How much slower a well-behaved client's p99 may get while an attack runs than it was alone, in the same run: a
/// ratio, so that a machine busy with other work (a parallel build) slows both alike and fails neither.
pub const SLOWDOWN: u32 = 5;
/// The p99 alone is taken as at least this: a few milliseconds alone are mostly scheduling noise, and five times
/// noise would fail a server that is not slowed at all.
pub const P99_FLOOR: Duration = Duration::from_millis(20);

pub fn assert_not_slowed(attacked: Duration, alone: Duration) {
    let limit = alone.max(P99_FLOOR) * SLOWDOWN;
    assert!(attacked <= limit, "p99 {attacked:?} beside the attack, {alone:?} alone: over {SLOWDOWN} × (limit {limit:?})");
}

pub fn addr(server: &Server) -> String {
    server.base.trim_start_matches("http://").to_string()
}

/// Lets this test process open as many sockets as its hard limit allows (the attacks open over a thousand).
pub fn raise_own_file_limit() {
    assert!(pedcast::serve::conn::raise_file_limit() >= 4096, "these tests need an open-file hard limit of at least 4096");
}

/// Typical scenes, one after another on one keep-alive client, for `span`: every answer must be a 200.
pub fn typical_latencies(url: &str, span: Duration) -> Vec<Duration> {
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

pub fn p99(mut took: Vec<Duration>) -> Duration {
    assert!(took.len() >= 20, "only {} requests", took.len());
    took.sort();
    took[(took.len() * 99).div_ceil(100) - 1]
}

/// Peak RSS of `pid` while `work` runs, sampled every 20 ms.
pub fn peak_rss_during<T: Send>(pid: i32, work: impl FnOnce() -> T + Send) -> (T, f64) {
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

pub fn gauges_back_to_zero(server: &Server) {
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
pub fn slow_uploads(addr: &str, n: usize, stop: &AtomicBool) -> usize {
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
