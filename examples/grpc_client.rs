//! Reads a scene JSON (the body of `POST /v1/predict`), sends it to pedcast's gRPC API with `Predict`, and prints a
//! summary: the model, the seed, and for each pedestrian where its mean forecast ends.
//!
//! ```sh
//! cargo run --example grpc_client -- examples/typical.json --addr http://127.0.0.1:50051 --model linear
//! ```
//!
//! `--addr` is the server's gRPC URL; when pedcast is deployed behind its load balancer, it is the load
//! balancer's address.
//!
//! Surviving a replica loss: ListModels and Predict are sent again on a fresh connection (after 50 ms, doubling to
//! 1 s) on UNAVAILABLE or a transport failure (connection refused or reset, GOAWAY), for up to `--retry-for`
//! seconds (default 30) each; other error codes are final. The request always carries a seed (`--seed`, else the
//! scene's, else 1), so a resent request gets the same forecast. The last line reports
//! `retries R, reconnects C, lost L`.
//!
//! Exit status: 0 with a forecast; 1 when the server refuses the request, nothing listens at `--addr` at the start, or
//! a call is lost (no answer within `--retry-for`); 2 for bad arguments.

// Shared with grpc_load; not every example uses every part of it.
#[allow(dead_code)]
#[path = "support/retry.rs"]
mod retry;

use std::time::{Duration, Instant};

use pedcast::grpc::pb::ListModelsRequest;
use retry::{Conn, Failure};

/// The seed when neither `--seed` nor the scene has one: a resent request must be answered the same.
const DEFAULT_SEED: u64 = 1;

fn usage() -> ! {
    eprintln!("usage: grpc_client SCENE.json [--addr http://127.0.0.1:50051] [--model NAME] [--seed N] [--samples S] [--retry-for SECONDS]");
    std::process::exit(2)
}

/// Prints why a call has no answer and exits 1 (after the retry counters, which tell whether it was retried).
fn fail(call: &str, failure: Failure, conn: &Conn) -> ! {
    let (what, status) = match failure {
        Failure::Refused(s) => ("failed", s),
        Failure::Lost(s) => ("lost after retrying", s),
    };
    eprintln!("{call} {what}: {:?}: {}", status.code(), status.message());
    report_counts(conn);
    std::process::exit(1);
}

fn report_counts(conn: &Conn) {
    let c = conn.counts;
    println!("retries {}, reconnects {}, lost {}", c.retries, c.reconnects, c.lost);
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut scene, mut addr, mut model, mut seed, mut samples) = (None, "http://127.0.0.1:50051".to_string(), None, None, None);
    let mut retry_for = 30.0f64;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--addr" => addr = args.next().unwrap_or_else(|| usage()),
            "--model" => model = Some(args.next().unwrap_or_else(|| usage())),
            "--seed" => seed = Some(args.next().and_then(|s| s.parse().ok()).unwrap_or_else(|| usage())),
            "--samples" => samples = Some(args.next().and_then(|s| s.parse().ok()).unwrap_or_else(|| usage())),
            "--retry-for" => retry_for = args.next().and_then(|s| s.parse().ok()).filter(|s: &f64| s.is_finite() && *s >= 0.0).unwrap_or_else(|| usage()),
            "-h" | "--help" => usage(),
            path if scene.is_none() => scene = Some(path.to_string()),
            _ => usage(),
        }
    }
    let scene = scene.unwrap_or_else(|| usage());
    let bytes = std::fs::read(&scene).map_err(|e| format!("cannot read {scene}: {e}"))?;
    let mut req = pedcast::wire::json::parse::<pedcast::scene::PredictRequest>(&bytes).map_err(|e| format!("{scene}: {e}"))?;
    req.model = model.or(req.model);
    req.seed = Some(seed.or(req.seed).unwrap_or(DEFAULT_SEED));
    req.num_samples = samples.or(req.num_samples);
    let request = pedcast::grpc::from_core(&req, "grpc-client-1");

    let mut conn = Conn::open(&addr, Duration::from_secs_f64(retry_for)).await?;
    let models = match conn.call(|mut c| async move { c.list_models(ListModelsRequest {}).await }).await {
        Ok(m) => m,
        Err(f) => fail("ListModels", f, &conn),
    };
    println!("server {addr}: models {} (default {})", models.models.iter().map(|m| m.name.as_str()).collect::<Vec<_>>().join(", "), models.default_model);

    let started = Instant::now();
    let call = |mut c: retry::Client| {
        let request = request.clone();
        async move { c.predict(request).await }
    };
    let resp = match conn.call(call).await {
        Ok(r) => r,
        Err(f) => fail("Predict", f, &conn),
    };
    let took = started.elapsed();
    println!(
        "request {}: model {} ({}), seed {}, {} samples, t0 {} s, horizon {}..{} s, {:.1} ms",
        resp.request_id,
        resp.model,
        resp.model_version,
        resp.seed,
        resp.num_samples,
        resp.t0,
        resp.horizon.first().unwrap_or(&0.0),
        resp.horizon.last().unwrap_or(&0.0),
        took.as_secs_f64() * 1e3
    );
    println!("pedestrians: {}, skipped: {}", resp.pedestrians.len(), resp.skipped.len());
    for p in &resp.pedestrians {
        let n = p.mean.len();
        let (x, y) = if n >= 2 { (p.mean[n - 2], p.mean[n - 1]) } else { (f32::NAN, f32::NAN) };
        println!("  {:>10}  observed {}/8  mean at +4.8 s: ({x:.2}, {y:.2})  samples {}", p.id, p.observed_steps, p.samples.len() / 24);
    }
    for s in &resp.skipped {
        println!("  {:>10}  skipped: {}", s.id, s.reason);
    }
    report_counts(&conn);
    Ok(())
}
