//! Memory under steady load with nothing scraping `/metrics` (issue 32): the real binary answers 8,000 batches of 16
//! cheap scenes (128,000 forecasts of `linear`) over keep-alive connections, and its RSS after them must be within
//! a small margin of its RSS after the first fifth (the first tenth is still the heap's warm-up). Before the
//! recorder's upkeep ran on its own, every request's histogram samples stayed in memory until a scrape, and this
//! grew by several MB. A memory slope, not a timing: a busy machine only makes the run slower.

use crate::common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::{linear_only_models, Server};

const REQUESTS: usize = 8_000;
/// Four clients of 16 scenes each fit the default queue (64 places beyond the running ones) at once.
const CLIENTS: usize = 4;
/// Scenes per request: every request is a batch of `linear` forecasts, whose every scene records four histogram
/// samples (validation, queue wait, inference, pedestrians), so that a leak of samples shows in seconds.
const SCENES: usize = 16;
/// What RSS may grow by from the first fifth of the requests to the end. Without the recorder's upkeep it grew by
/// 9.3 MB over the last 6,400 of 8,000 batches here (about 90 bytes per scene); with it, by 0.8 and 1.8 MB in two
/// runs, and by 1.4 MB with `/metrics` scraped every 0.5 s: steps of the heap that shrink as it settles, not a leak.
const MARGIN_BYTES: u64 = 4 << 20;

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

#[test]
fn memory_stays_flat_under_load_when_nothing_scrapes() {
    let models = linear_only_models();
    let server = Server::start_with_models(models.path(), &[]);
    let host = server.base.trim_start_matches("http://").to_string();
    let body = format!(r#"{{"scenes":[{}]}}"#, vec![scene(); SCENES].join(","));
    let batch = format!("POST /v1/predict/batch HTTP/1.1\r\nhost: {host}\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n{body}", body.len())
        .into_bytes();
    assert_eq!(KeepAlive::connect(&server.base).send(&batch), 200, "the soak batch is answered");

    let done = Arc::new(AtomicUsize::new(0));
    let started = Instant::now();
    let clients: Vec<_> = (0..CLIENTS)
        .map(|c| {
            let (base, done, batch) = (server.base.clone(), done.clone(), batch.clone());
            std::thread::spawn(move || {
                let mut conn = KeepAlive::connect(&base);
                for i in (c..REQUESTS).step_by(CLIENTS) {
                    assert_eq!(conn.send(&batch), 200, "request {i}");
                    done.fetch_add(1, Ordering::Relaxed);
                }
            })
        })
        .collect();
    // RSS at every tenth of the requests, for the message; the assertion compares the end with the second tenth.
    let mut tenths = Vec::new();
    for tenth in 1..=10 {
        while done.load(Ordering::Relaxed) < REQUESTS * tenth / 10 && !clients.iter().all(|c| c.is_finished()) {
            std::thread::sleep(Duration::from_millis(5));
        }
        tenths.push(rss_bytes(server.pid()));
    }
    for client in clients {
        client.join().expect("client");
    }
    let (after_a_fifth, at_the_end) = (tenths[1], rss_bytes(server.pid()));
    let grown = at_the_end.saturating_sub(after_a_fifth);
    let curve: Vec<String> = tenths.iter().map(|b| format!("{:.1}", *b as f64 / 1e6)).collect();
    println!(
        "{REQUESTS} requests in {:.1} s; RSS at each tenth (MB): {}; {:.2} bytes per request after the first fifth",
        started.elapsed().as_secs_f64(),
        curve.join(", "),
        (at_the_end as f64 - after_a_fifth as f64) / (REQUESTS as f64 * 0.8),
    );
    assert!(
        grown <= MARGIN_BYTES,
        "RSS grew by {grown} bytes over {} requests with nothing scraping (MB at each tenth: {})",
        REQUESTS * 4 / 5,
        curve.join(", ")
    );

    // The samples were folded into the histograms, not dropped: one scrape now sees every request.
    let text = common::client().get(server.url("/metrics")).send().expect("scrape").text().expect("body");
    let count = common::metric_in(&text, r#"pedcast_inference_seconds_count{model="linear"}"#).expect("the inference histogram in /metrics");
    assert_eq!(count as usize, (REQUESTS + 1) * SCENES, "the inference histogram counts every scene");
}
