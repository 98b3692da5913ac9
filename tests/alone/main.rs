//! The tests that must have the machine to themselves: each compares a well-behaved client's p99 beside an attack
//! (tests/it/common/attack.rs) with its p99 alone just before, and another test starting or ending between the two
//! measurements on this 2-core machine moved the ratio past `SLOWDOWN` once (123 ms against 22 ms alone) where the
//! test alone passed three times. `cargo test` runs its test binaries one after another, so nothing of the suite
//! runs beside this binary, and its two tests take turns.

#[path = "../it/common/mod.rs"]
mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use common::attack::*;
use common::*;

static TURN: Mutex<()> = Mutex::new(());

fn alone() -> MutexGuard<'static, ()> {
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[test]
fn five_hundred_slow_uploads_neither_starve_nor_slow_complete_requests() {
    let _turn = alone();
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
    let _turn = alone();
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
