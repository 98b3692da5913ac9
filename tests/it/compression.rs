//! Compression against the real server: REST answers in gzip or zstd when the client accepts them, bodies sent in
//! gzip or zstd, the body limit held to the decoded size (a gzip bomb gets 413 and is never inflated whole), other
//! codings refused 415; gRPC per-call compression both ways and its message limit on the decoded size.

use crate::common;

use std::io::{Read, Write};
use std::time::Duration;

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient};
use serde_json::Value;
use tonic::codec::CompressionEncoding;
use tonic::Code;

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(bytes).unwrap();
    enc.finish().unwrap()
}

fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes).read_to_end(&mut out).expect("valid gzip");
    out
}

/// (status, headers, raw body bytes): reqwest here decodes nothing (no gzip/zstd features), so the bytes are the
/// server's own.
fn raw_post(url: &str, headers: &[(&str, &str)], body: Vec<u8>) -> (u16, reqwest::header::HeaderMap, Vec<u8>) {
    let mut req = client().post(url).header("content-type", "application/json");
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let resp = req.body(body).send().expect("request");
    let (status, headers) = (resp.status().as_u16(), resp.headers().clone());
    (status, headers, resp.bytes().expect("body").to_vec())
}

fn header<'a>(headers: &'a reqwest::header::HeaderMap, name: &str) -> Option<&'a str> {
    headers.get(name).and_then(|v| v.to_str().ok())
}

/// A server on models/linear.onnx alone (ready in well under a second), with `extra` flags; the folder lives as
/// long as the server.
fn start(extra: &[&str]) -> (Server, tempfile::TempDir) {
    let models = linear_only_models();
    (Server::start_with_models(models.path(), extra), models)
}

fn scene() -> Vec<u8> {
    std::fs::read(root().join("examples/typical.json")).expect("examples/typical.json")
}

/// The peak RSS of a process so far (VmHWM), in bytes.
fn peak_rss(pid: i32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc status");
    let kb: u64 = status.lines().find_map(|l| l.strip_prefix("VmHWM:")).and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok()).expect("VmHWM");
    kb * 1024
}

#[test]
fn rest_answers_in_the_coding_the_client_accepts_and_reads_compressed_bodies() {
    let (server, _models) = start(&[]);
    let url = server.url("/v1/predict");
    let body = scene();

    let (status, headers, plain) = raw_post(&url, &[], body.clone());
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&plain));
    assert_eq!(header(&headers, "content-encoding"), None, "no Accept-Encoding, no coding");
    let forecast: Value = serde_json::from_slice(&plain).expect("JSON");
    assert!(forecast["pedestrians"].as_array().unwrap().len() >= 10, "{forecast}");

    let (status, headers, gz) = raw_post(&url, &[("accept-encoding", "gzip")], body.clone());
    assert_eq!((status, header(&headers, "content-encoding")), (200, Some("gzip")));
    // One Vary header per layer that varies (/v1/predict also varies by Accept): any of them may name it.
    assert!(headers.get_all("vary").iter().any(|v| v.to_str().is_ok_and(|v| v.to_ascii_lowercase().contains("accept-encoding"))), "{headers:?}");
    assert_eq!(gunzip(&gz), plain, "the gzip answer is the plain answer's bytes");
    assert!(gz.len() * 10 < plain.len() * 7, "gzip {} bytes of {}", gz.len(), plain.len());

    let (status, headers, zs) = raw_post(&url, &[("accept-encoding", "zstd")], body.clone());
    assert_eq!((status, header(&headers, "content-encoding")), (200, Some("zstd")));
    assert_eq!(zstd::decode_all(&zs[..]).expect("valid zstd"), plain);
    assert!(zs.len() * 10 < plain.len() * 7, "zstd {} bytes of {}", zs.len(), plain.len());

    // A coding the server does not make is not used.
    let (status, headers, same) = raw_post(&url, &[("accept-encoding", "br")], body.clone());
    assert_eq!((status, header(&headers, "content-encoding"), same.as_slice()), (200, None, plain.as_slice()));

    // Bodies in gzip and zstd give the same answer as the plain body.
    let (status, _, from_gzip) = raw_post(&url, &[("content-encoding", "gzip")], gzip(&body));
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&from_gzip));
    assert_eq!(from_gzip, plain);
    let (status, _, from_zstd) = raw_post(&url, &[("content-encoding", "zstd")], zstd::encode_all(&body[..], 3).unwrap());
    assert_eq!((status, from_zstd), (200, plain.clone()));
    // Both at once: a gzip body, a zstd answer.
    let (status, headers, both) = raw_post(&url, &[("content-encoding", "gzip"), ("accept-encoding", "zstd")], gzip(&body));
    assert_eq!((status, header(&headers, "content-encoding")), (200, Some("zstd")));
    assert_eq!(zstd::decode_all(&both[..]).unwrap(), plain);

    // Error answers are compressed too, and stay the API's error JSON.
    let (status, headers, err) = raw_post(&url, &[("accept-encoding", "gzip")], b"{\"frames\": [}".repeat(8));
    assert_eq!(header(&headers, "content-encoding"), Some("gzip"));
    let err: Value = serde_json::from_slice(&gunzip(&err)).unwrap();
    assert_error(status, &err, 400, "malformed_json");
}

#[test]
fn rest_refuses_other_codings_and_broken_gzip_with_the_api_errors() {
    let (server, _models) = start(&[]);
    let url = server.url("/v1/predict");
    let (status, headers, body) = raw_post(&url, &[("content-encoding", "br")], scene());
    let err: Value = serde_json::from_slice(&body).expect("error JSON");
    assert_error(status, &err, 415, "unsupported_content_encoding");
    assert_eq!(header(&headers, "accept-encoding"), Some("gzip, zstd"));

    // Not gzip at all, and gzip cut short: the body cannot be read.
    for broken in [b"this is not gzip".to_vec(), gzip(&scene())[..200].to_vec()] {
        let (status, _, body) = raw_post(&url, &[("content-encoding", "gzip")], broken);
        let err: Value = serde_json::from_slice(&body).expect("error JSON");
        assert_error(status, &err, 400, "malformed_json");
    }
}

/// gzip of `chunks` MiB of spaces, made without compressing them all: after a sync flush, each further MiB of
/// spaces compresses to the same bytes (the window holds only spaces), so the stream is the first MiB's bytes, that
/// steady MiB's bytes repeated, the final block and the trailer (CRC-32 combined per chunk, size mod 2^32). The
/// test `the_bomb_is_valid_gzip` decodes a small one whole.
fn gzip_bomb(chunks: usize) -> Vec<u8> {
    assert!(chunks >= 4);
    let chunk = vec![b' '; 1 << 20];
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    let mut pieces = Vec::new();
    for _ in 0..4 {
        enc.write_all(&chunk).unwrap();
        enc.flush().unwrap();
        pieces.push(std::mem::take(enc.get_mut()));
    }
    assert!(pieces[1] == pieces[2] && pieces[2] == pieces[3], "no steady state: {:?}", pieces.iter().map(Vec::len).collect::<Vec<_>>());
    let end = enc.finish().unwrap();
    let (last_block, _trailer_of_4) = end.split_at(end.len() - 8);
    let mut bomb = pieces[0].clone();
    for _ in 1..chunks {
        bomb.extend_from_slice(&pieces[1]);
    }
    bomb.extend_from_slice(last_block);
    let (mut crc, mut one) = (flate2::Crc::new(), flate2::Crc::new());
    one.update(&chunk);
    for _ in 0..chunks {
        crc.combine(&one);
    }
    bomb.extend_from_slice(&crc.sum().to_le_bytes());
    bomb.extend_from_slice(&((chunks as u64 * chunk.len() as u64) as u32).to_le_bytes());
    bomb
}

#[test]
fn the_bomb_is_valid_gzip() {
    let bomb = gzip_bomb(9);
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(&bomb[..]).read_to_end(&mut out).expect("valid gzip, CRC and size included");
    assert_eq!(out.len(), 9 << 20);
    assert!(out.iter().all(|&b| b == b' '));
}

#[test]
fn a_gzip_bomb_gets_413_after_the_limit_never_inflated_whole() {
    let limit = 4 * 1024 * 1024;
    let (server, _models) = start(&[]);
    let url = server.url("/v1/predict");
    // 1 GiB of spaces (valid JSON whitespace, so only the size can refuse it) in about 1 MB of gzip.
    let inflated = 1usize << 30;
    let bomb = gzip_bomb(inflated >> 20);
    assert!(bomb.len() < limit / 2, "the bomb itself ({} bytes) is under the limit", bomb.len());
    // Warm up, so that the peak RSS before already counts the first request's allocations.
    assert_eq!(raw_post(&url, &[("content-encoding", "gzip")], gzip(&scene())).0, 200);
    let before = peak_rss(server.pid());
    let started = std::time::Instant::now();
    let (status, _, body) = raw_post(&url, &[("content-encoding", "gzip")], bomb.clone());
    let took = started.elapsed();
    let err: Value = serde_json::from_slice(&body).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&body)));
    assert_error(status, &err, 413, "body_too_large");
    let grown = peak_rss(server.pid()).saturating_sub(before);
    println!("gzip bomb: {} bytes of gzip for {inflated} bytes; 413 in {took:?}; peak RSS grew {grown} bytes", bomb.len());
    assert!(grown < 64 << 20, "peak RSS grew {grown} bytes: the bomb was inflated beyond the limit");
    // The same bomb under a larger limit is still refused: the limit, not the coding, refuses it.
    drop(server);
    let (server, _models) = start(&["--max-body-bytes", "16777216"]);
    let (status, _, body) = raw_post(&server.url("/v1/predict"), &[("content-encoding", "gzip")], bomb);
    assert_error(status, &serde_json::from_slice(&body).unwrap(), 413, "body_too_large");
    // A compressed body that inflates to just under the limit is read (and then judged as JSON: whitespace only).
    let (status, _, body) = raw_post(&server.url("/v1/predict"), &[("content-encoding", "gzip")], gzip(&vec![b' '; 8 << 20]));
    assert_error(status, &serde_json::from_slice(&body).unwrap(), 400, "malformed_json");
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

fn grpc_request(request_id: &str) -> pb::PredictRequest {
    let mut req: pedcast::scene::PredictRequest = pedcast::wire::json::parse(&scene()).expect("scene parses");
    req.seed = Some(7);
    pedcast::grpc::from_core(&req, request_id)
}

#[test]
fn grpc_compresses_per_call_both_ways_and_limits_the_decoded_message() {
    let (server, _models) = start(&["--grpc-max-recv-bytes", "1048576"]);
    rt().block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(server.grpc.clone()).unwrap().connect().await.expect("connect");
        let mut plain = PredictorClient::new(channel.clone());
        let want = plain.predict(grpc_request("plain")).await.expect("plain call");
        assert_eq!(want.metadata().get("grpc-encoding"), None, "a client that accepts no coding gets none");
        let want = want.into_inner();
        assert!(want.pedestrians.len() >= 10);
        for encoding in [CompressionEncoding::Gzip, CompressionEncoding::Zstd] {
            let name = format!("{encoding:?}").to_lowercase();
            let mut client = PredictorClient::new(channel.clone()).send_compressed(encoding).accept_compressed(encoding);
            let got = client.predict(grpc_request("plain")).await.unwrap_or_else(|s| panic!("{name}: {s:?}"));
            assert_eq!(got.metadata().get("grpc-encoding").and_then(|v| v.to_str().ok()), Some(name.as_str()), "{name}: {:?}", got.metadata());
            assert_eq!(got.into_inner(), want, "{name}: the same forecast");
        }
        // A message of 2 MB that compresses to a few kB: within the limit on the wire, beyond it decoded.
        let mut bomb = grpc_request("x".repeat(2 << 20).as_str());
        bomb.model = String::new();
        let mut gz = PredictorClient::new(channel.clone()).send_compressed(CompressionEncoding::Gzip);
        let status = gz.predict(bomb.clone()).await.expect_err("over the decoded limit");
        assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
        assert!(status.message().contains("1048576"), "{status:?}");
        // Uncompressed, the same message is over the limit as it stands (tonic's OUT_OF_RANGE).
        let status = plain.predict(bomb).await.expect_err("over the limit");
        assert_eq!(status.code(), Code::OutOfRange, "{status:?}");
        // And the channel still serves.
        tokio::time::timeout(Duration::from_secs(30), gz.predict(grpc_request("after"))).await.expect("in time").expect("served after the bomb");
    });
}
