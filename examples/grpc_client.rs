//! Reads a scene JSON (the body of `POST /v1/predict`), sends it to pedcast's gRPC API with `Predict`, and prints a
//! summary: the model, the seed, and for each pedestrian where its mean forecast ends.
//!
//! ```sh
//! cargo run --example grpc_client -- examples/typical.json --addr http://127.0.0.1:50051 --model linear
//! ```

use std::time::Instant;

use pedcast::grpc::pb::predictor_client::PredictorClient;
use pedcast::grpc::pb::ListModelsRequest;

fn usage() -> ! {
    eprintln!("usage: grpc_client SCENE.json [--addr http://127.0.0.1:50051] [--model NAME] [--seed N] [--samples S]");
    std::process::exit(2)
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut scene, mut addr, mut model, mut seed, mut samples) = (None, "http://127.0.0.1:50051".to_string(), None, None, None);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--addr" => addr = args.next().unwrap_or_else(|| usage()),
            "--model" => model = Some(args.next().unwrap_or_else(|| usage())),
            "--seed" => seed = Some(args.next().and_then(|s| s.parse().ok()).unwrap_or_else(|| usage())),
            "--samples" => samples = Some(args.next().and_then(|s| s.parse().ok()).unwrap_or_else(|| usage())),
            "-h" | "--help" => usage(),
            path if scene.is_none() => scene = Some(path.to_string()),
            _ => usage(),
        }
    }
    let scene = scene.unwrap_or_else(|| usage());
    let bytes = std::fs::read(&scene).map_err(|e| format!("cannot read {scene}: {e}"))?;
    let mut req = pedcast::json::parse::<pedcast::scene::PredictRequest>(&bytes).map_err(|e| format!("{scene}: {e}"))?;
    req.model = model.or(req.model);
    req.seed = seed.or(req.seed);
    req.num_samples = samples.or(req.num_samples);
    let request = pedcast::grpc::from_core(&req, "grpc-client-1");

    let mut client = PredictorClient::connect(addr.clone()).await.map_err(|e| format!("cannot connect to {addr}: {e}"))?.max_decoding_message_size(64 << 20);
    let models = client.list_models(ListModelsRequest {}).await?.into_inner();
    println!("server {addr}: models {} (default {})", models.models.iter().map(|m| m.name.as_str()).collect::<Vec<_>>().join(", "), models.default_model);

    let started = Instant::now();
    let resp = match client.predict(request).await {
        Ok(r) => r.into_inner(),
        Err(status) => {
            eprintln!("Predict failed: {:?}: {}", status.code(), status.message());
            std::process::exit(1);
        }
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
    Ok(())
}
