//! gRPC load generator (there is no ghz here): C concurrent clients, each on its own HTTP/2 connection, call
//! `Predict` (unary) or keep one `PredictStream` open (stream) for D seconds with the same scene, and it prints
//! the throughput and the latency percentiles of the answers. Used by scripts/bench-grpc.sh.
//!
//! ```sh
//! cargo run --release --example grpc_load -- --addr http://127.0.0.1:50051 --scene examples/typical.json \
//!     --mode unary --concurrency 32 --duration 10
//! ```
//!
//! Latency is from sending a request to receiving its answer. In stream mode each client keeps `--depth`
//! requests outstanding on its stream (1: send, wait for the answer, send the next). Answers carrying an error
//! (or failed calls) are counted as errors and left out of the latency figures.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use pedcast::grpc::pb::predictor_client::PredictorClient;
use pedcast::grpc::pb::PredictRequest;
use tonic::transport::Channel;

#[derive(Clone)]
struct Opts {
    addr: String,
    scene: String,
    mode: String,
    concurrency: usize,
    duration: f64,
    warmup: f64,
    depth: usize,
    model: Option<String>,
    samples: Option<i64>,
    json: bool,
}

fn usage() -> ! {
    eprintln!(
        "usage: grpc_load --scene SCENE.json [--addr http://127.0.0.1:50051] [--mode unary|stream] [--concurrency C] \
         [--duration D_SECONDS] [--warmup SECONDS] [--depth N] [--model NAME] [--samples S] [--json]"
    );
    std::process::exit(2)
}

fn parse() -> Opts {
    let mut o = Opts {
        addr: "http://127.0.0.1:50051".into(),
        scene: String::new(),
        mode: "unary".into(),
        concurrency: 16,
        duration: 10.0,
        warmup: 1.0,
        depth: 1,
        model: None,
        samples: None,
        json: false,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| usage());
        match a.as_str() {
            "--addr" => o.addr = val(),
            "--scene" => o.scene = val(),
            "--mode" => o.mode = val(),
            "--concurrency" | "-c" => o.concurrency = val().parse().unwrap_or_else(|_| usage()),
            "--duration" | "-d" => o.duration = val().parse().unwrap_or_else(|_| usage()),
            "--warmup" => o.warmup = val().parse().unwrap_or_else(|_| usage()),
            "--depth" => o.depth = val().parse().unwrap_or_else(|_| usage()),
            "--model" => o.model = Some(val()),
            "--samples" => o.samples = Some(val().parse().unwrap_or_else(|_| usage())),
            "--json" => o.json = true,
            _ => usage(),
        }
    }
    if o.scene.is_empty() || !["unary", "stream"].contains(&o.mode.as_str()) || o.concurrency == 0 || o.depth == 0 {
        usage();
    }
    o
}

/// What one client saw: latencies (s) of good answers, and errors, inside the measured window.
#[derive(Default)]
struct Tally {
    latencies: Vec<f64>,
    errors: u64,
}

async fn unary(mut client: PredictorClient<Channel>, req: PredictRequest, start: Instant, end: Instant) -> Tally {
    let mut t = Tally::default();
    loop {
        let sent = Instant::now();
        if sent >= end {
            return t;
        }
        let ok = client.predict(req.clone()).await.is_ok();
        if sent >= start {
            if ok {
                t.latencies.push(sent.elapsed().as_secs_f64());
            } else {
                t.errors += 1;
            }
        }
    }
}

async fn stream(mut client: PredictorClient<Channel>, req: PredictRequest, depth: usize, start: Instant, end: Instant) -> Tally {
    let mut t = Tally::default();
    let (tx, rx) = tokio::sync::mpsc::channel::<PredictRequest>(depth);
    let mut answers = match client.predict_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await {
        Ok(r) => r.into_inner(),
        Err(_) => {
            t.errors += 1;
            return t;
        }
    };
    let mut sent: VecDeque<Instant> = VecDeque::new();
    let mut tx = Some(tx);
    loop {
        // keep `depth` outstanding until the end, then only collect
        while let Some(s) = tx.as_ref() {
            if Instant::now() >= end {
                tx = None;
                break;
            }
            if sent.len() >= depth {
                break;
            }
            if s.send(req.clone()).await.is_err() {
                tx = None;
                break;
            }
            sent.push_back(Instant::now());
        }
        if sent.is_empty() {
            return t;
        }
        match answers.message().await {
            Ok(Some(a)) => {
                let at = sent.pop_front().expect("an answer per request");
                if at >= start && at < end {
                    if a.error.is_none() {
                        t.latencies.push(at.elapsed().as_secs_f64());
                    } else {
                        t.errors += 1;
                    }
                }
            }
            Ok(None) | Err(_) => {
                t.errors += sent.len() as u64;
                return t;
            }
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[i.clamp(1, sorted.len()) - 1]
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let o = parse();
    let bytes = std::fs::read(&o.scene).map_err(|e| format!("cannot read {}: {e}", o.scene))?;
    let mut scene = pedcast::json::parse::<pedcast::scene::PredictRequest>(&bytes).map_err(|e| format!("{}: {e}", o.scene))?;
    scene.model = o.model.clone().or(scene.model);
    scene.num_samples = o.samples.or(scene.num_samples);
    let req = pedcast::grpc::from_core(&scene, "load");

    // One connection per client, as wrk and oha open one per connection; each checked once before timing.
    let mut clients = Vec::with_capacity(o.concurrency);
    for _ in 0..o.concurrency {
        let channel = Channel::from_shared(o.addr.clone())?.connect().await.map_err(|e| format!("cannot connect to {}: {e}", o.addr))?;
        let mut c = PredictorClient::new(channel).max_decoding_message_size(256 << 20).max_encoding_message_size(256 << 20);
        if let Err(s) = c.predict(req.clone()).await {
            return Err(format!("the scene is refused: {:?}: {}", s.code(), s.message()).into());
        }
        clients.push(c);
    }
    let start = Instant::now() + Duration::from_secs_f64(o.warmup);
    let end = start + Duration::from_secs_f64(o.duration);
    let tasks: Vec<_> = clients
        .into_iter()
        .map(|c| {
            let (req, mode, depth) = (req.clone(), o.mode.clone(), o.depth);
            tokio::spawn(async move {
                if mode == "unary" {
                    unary(c, req, start, end).await
                } else {
                    stream(c, req, depth, start, end).await
                }
            })
        })
        .collect();
    let mut all = Tally::default();
    for t in tasks {
        let t = t.await?;
        all.latencies.extend(t.latencies);
        all.errors += t.errors;
    }
    all.latencies.sort_by(|a, b| a.total_cmp(b));
    let ms = |p: f64| (percentile(&all.latencies, p) * 1e5).round() / 1e2;
    let n = all.latencies.len();
    let rps = n as f64 / o.duration;
    let peds = req.frames.last().map_or(0, |f| f.agents.iter().filter(|a| a.r#type == pedcast::grpc::pb::AgentType::Pedestrian as i32).count());
    if o.json {
        let v = serde_json::json!({
            "mode": o.mode, "concurrency": o.concurrency, "depth": o.depth, "duration_s": o.duration, "scene": o.scene,
            "requests": n, "errors": all.errors, "requests_per_s": (rps * 10.0).round() / 10.0,
            "p50_ms": ms(50.0), "p90_ms": ms(90.0), "p99_ms": ms(99.0), "max_ms": ms(100.0),
        });
        println!("{v}");
    } else {
        println!(
            "grpc_load {} against {}: {} ({} pedestrians in the last frame), {} clients{} for {:.1} s",
            o.mode,
            o.addr,
            o.scene,
            peds,
            o.concurrency,
            if o.mode == "stream" { format!(" × depth {}", o.depth) } else { String::new() },
            o.duration
        );
        println!("  {n} answers, {} errors, {rps:.1} requests/s", all.errors);
        println!("  latency p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms", ms(50.0), ms(90.0), ms(99.0), ms(100.0));
    }
    Ok(())
}
