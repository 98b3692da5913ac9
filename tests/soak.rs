//! Memory under steady load with nothing scraping `/metrics` (issue 32): the real binary answers a few hundred
//! thousand cheap requests over keep-alive connections, and its RSS after them must be within a small margin of its
//! RSS after the first tenth. Before the recorder's upkeep ran on its own, every request's histogram samples stayed
//! in memory until a scrape, and this grew by several MB. A memory slope, not a timing: a busy machine only makes
//! the run slower.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::{linear_only_models, Server};

const REQUESTS: usize = 200_000;
const CLIENTS: usize = 4;
/// Every PREDICT_EVERY-th request is a `linear` forecast (five histograms each), the others `GET /readyz` (one).
const PREDICT_EVERY: usize = 16;
/// What RSS may grow by from the first tenth to the end. The leak grew by about 8 MB here (18 bytes per `/readyz`
/// and about 140 per forecast over 270,000 requests); the allocator's noise is well under 1 MB.
const MARGIN_BYTES: u64 = 2 << 20;

/// One pedestrian walking east for 2.8 s, forecast by `linear` with 2 samples.
fn scene() -> String {
    let frames: Vec<String> =
        (0..8).map(|i| format!(r#"{{"t":{:.1},"agents":[{{"id":"p","type":"pedestrian","x":{:.1},"y":0.0}}]}}"#, i as f64 * 0.4, i as f64 * 0.5)).collect();
    format!(r#"{{"model":"linear","num_samples":2,"frames":[{}]}}"#, frames.join(","))
}

/// HTTP/1.1 over one kept-alive connection, without a client library's own allocations in the way.
struct KeepAlive {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl KeepAlive {
    fn connect(base: &str) -> KeepAlive {
        let addr = base.trim_start_matches("http://");
        let stream = TcpStream::connect(addr).expect("connect");
        stream.set_nodelay(true).expect("nodelay");
        stream.set_read_timeout(Some(Duration::from_secs(60))).expect("timeout");
        KeepAlive { reader: BufReader::new(stream.try_clone().expect("clone")), writer: stream }
    }

    /// Sends one request and reads its answer; returns the status.
    fn send(&mut self, request: &[u8]) -> u16 {
        self.writer.write_all(request).expect("send");
        let mut line = String::new();
        self.reader.read_line(&mut line).expect("status line");
        let status: u16 = line.split_whitespace().nth(1).and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("status line {line:?}"));
        let mut length = 0usize;
        loop {
            line.clear();
            self.reader.read_line(&mut line).expect("header");
            if line == "\r\n" || line.is_empty() {
                break;
            }
            if let Some((name, value)) = line.split_once(':') {
                if name.eq_ignore_ascii_case("content-length") {
                    length = value.trim().parse().expect("content-length");
                }
            }
        }
        let mut body = vec![0; length];
        self.reader.read_exact(&mut body).expect("body");
        status
    }
}

fn rss_bytes(pid: i32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("read /proc/PID/status");
    let kb: u64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()).and_then(|v| v.parse().ok()).expect("VmRSS");
    kb * 1024
}

/// The value of the first sample line of `/metrics` that starts with `prefix`.
fn metric(text: &str, prefix: &str) -> f64 {
    text.lines().find(|l| l.starts_with(prefix)).and_then(|l| l.rsplit(' ').next()).and_then(|v| v.parse().ok()).unwrap_or(0.0)
}

#[test]
fn memory_stays_flat_under_load_when_nothing_scrapes() {
    let models = linear_only_models();
    let server = Server::start_with_models(models.path(), &[]);
    let host = server.base.trim_start_matches("http://").to_string();
    let body = scene();
    let readyz = format!("GET /readyz HTTP/1.1\r\nhost: {host}\r\n\r\n").into_bytes();
    let predict =
        format!("POST /v1/predict HTTP/1.1\r\nhost: {host}\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{body}", body.len()).into_bytes();
    assert_eq!(KeepAlive::connect(&server.base).send(&predict), 200, "the soak scene is answered");

    let done = Arc::new(AtomicUsize::new(0));
    let started = Instant::now();
    let clients: Vec<_> = (0..CLIENTS)
        .map(|c| {
            let (base, done, readyz, predict) = (server.base.clone(), done.clone(), readyz.clone(), predict.clone());
            std::thread::spawn(move || {
                let mut conn = KeepAlive::connect(&base);
                for i in (c..REQUESTS).step_by(CLIENTS) {
                    let request = if i % PREDICT_EVERY == 0 { &predict } else { &readyz };
                    assert_eq!(conn.send(request), 200, "request {i}");
                    done.fetch_add(1, Ordering::Relaxed);
                }
            })
        })
        .collect();
    while done.load(Ordering::Relaxed) < REQUESTS / 10 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let after_a_tenth = rss_bytes(server.pid());
    for client in clients {
        client.join().expect("client");
    }
    let at_the_end = rss_bytes(server.pid());
    let grown = at_the_end.saturating_sub(after_a_tenth);
    println!(
        "{REQUESTS} requests in {:.1} s; RSS {:.1} MB after a tenth, {:.1} MB at the end: {:.2} bytes per request after the first tenth",
        started.elapsed().as_secs_f64(),
        after_a_tenth as f64 / 1e6,
        at_the_end as f64 / 1e6,
        (at_the_end as f64 - after_a_tenth as f64) / (REQUESTS as f64 * 0.9),
    );
    assert!(grown <= MARGIN_BYTES, "RSS grew by {grown} bytes over {} requests with nothing scraping", REQUESTS * 9 / 10);

    // The samples were folded into the histograms, not dropped: one scrape now sees every request.
    let text = common::client().get(server.url("/metrics")).send().expect("scrape").text().expect("body");
    let count = metric(&text, r#"pedcast_request_duration_seconds_count{route="/readyz",transport="http"}"#);
    let readyz_sent = REQUESTS - REQUESTS.div_ceil(PREDICT_EVERY);
    assert_eq!(count as usize, readyz_sent, "the /readyz latency histogram counts every request");
}
