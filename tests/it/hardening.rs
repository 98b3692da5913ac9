//! Hardening I: what one client can do to the others, against the real server with default flags unless a test
//! says otherwise. Bounded loops on loopback; each test takes seconds.

use crate::common;

use std::io::Write;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use common::*;
use serde_json::{json, Value};

/// Sends a whole request on a raw connection; the caller hangs up by dropping it before the answer.
fn post_raw(server: &Server, path: &str, body: &str) -> TcpStream {
    let addr = server.base.trim_start_matches("http://").to_string();
    let mut s = TcpStream::connect(addr).expect("connect");
    write!(s, "POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}", body.len()).unwrap();
    s.flush().unwrap();
    s
}

/// Sends a whole request on a raw connection and hangs up before the answer.
fn post_and_hang_up(server: &Server, path: &str, body: &str) {
    let s = post_raw(server, path, body);
    std::thread::sleep(Duration::from_millis(150));
    drop(s);
}

/// Crowded scenes (150 pedestrians, 40 vehicles) that keep one inference slot busy for a while.
fn crowded(model: &str, seed: u64) -> Value {
    let mut s = synth(150, 40, seed, 2.5);
    s["model"] = json!(model);
    s["seed"] = json!(seed);
    s
}

#[test]
fn the_costliest_legal_scenes_keep_memory_bounded_and_give_it_back() {
    let server = Server::start_shipped(&[]);
    let pid = server.pid();
    let url = server.url("/v1/predict");
    assert_eq!(post_json(&url, &synth(12, 6, 1, 2.5)).0, 200);
    let idle = rss_mb(pid);
    eprintln!("idle after one typical scene: {idle:.0} MB");
    // At the default budgets (262,144 pairs and 3,000,000 pair-samples a scene, 3,000,000 running): the most
    // pairs (512 pedestrians, the most a full-pair social model admits: 262,144 pairs, 11 samples to stay within
    // the cost), two at once, for the pairwise models; the most pair-samples, for the per-sample social model,
    // whose second copy waits for the first (and may be refused when that takes longer than the queue timeout);
    // and the most pedestrians a scene may have, with vehicles at 20%, for the neighbourhood model.
    let limits = pedcast::validate::Limits::DEFAULT;
    let crowd = synth(limits.max_pedestrians, limits.max_pedestrians / 5, 7, 2.5);
    let mut wide = synth(512, 0, 5, 2.5);
    wide["num_samples"] = json!(11);
    let mut deep = synth(173, 0, 6, 2.5);
    deep["num_samples"] = json!(100);
    let peak = std::sync::atomic::AtomicU64::new(0);
    let done = std::sync::atomic::AtomicBool::new(false);
    let answers: Vec<(&str, Vec<(u16, Value)>)> = std::thread::scope(|s| {
        s.spawn(|| {
            while !done.load(std::sync::atomic::Ordering::SeqCst) {
                peak.fetch_max(rss_mb(pid) as u64, std::sync::atomic::Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        let mut answers = Vec::new();
        for (model, scene) in
            [("si-pvi-conv-vel", &wide), ("social-iwstcnn", &wide), ("social-lstm", &deep), ("si-pvi-conv", &deep), ("si-pvi-conv-vel-latent-k8", &crowd)]
        {
            let mut scene = scene.clone();
            scene["model"] = json!(model);
            let pair: Vec<(u16, Value)> = std::thread::scope(|t| {
                let hs: Vec<_> = (0..2).map(|_| t.spawn(|| post_json(&url, &scene))).collect();
                hs.into_iter().map(|h| h.join().unwrap()).collect()
            });
            eprintln!("{model}: {:?}, RSS peak so far {} MB", pair.iter().map(|a| a.0).collect::<Vec<_>>(), peak.load(std::sync::atomic::Ordering::SeqCst));
            answers.push((model, pair));
        }
        done.store(true, std::sync::atomic::Ordering::SeqCst);
        answers
    });
    for (model, pair) in &answers {
        assert_eq!(pair[0].0.min(pair[1].0), 200, "{model}: {pair:?}");
        for (status, body) in pair.iter().filter(|a| a.0 != 200) {
            assert_error(*status, body, 503, "overloaded");
        }
    }
    let peak = peak.into_inner() as f64;
    assert!(peak <= 1024.0, "RSS peaked at {peak:.0} MB (idle {idle:.0} MB)");
    wait_for("RSS back near idle", Duration::from_secs(5), || rss_mb(pid) <= 1.5 * idle);
}

#[test]
fn a_batch_whose_client_hangs_up_gives_its_queue_places_back_before_its_scenes_run() {
    let server = Server::start(&["--pool-size", "1"]);
    let batch = json!({"scenes": (0..40).map(|i| crowded("si-pvi-conv", i)).collect::<Vec<_>>()}).to_string();
    post_and_hang_up(&server, "/v1/predict/batch", &batch);
    wait_for("queue empty", Duration::from_secs(10), || metric(&server, "pedcast_queue_depth") == 0.0);
    // the next client is not stuck behind them
    let started = Instant::now();
    let mut next = synth(12, 6, 1, 2.5);
    next["model"] = json!("si-pvi-conv");
    assert_eq!(post_json(&server.url("/v1/predict"), &next).0, 200);
    assert!(started.elapsed() < Duration::from_secs(2), "{:?}", started.elapsed());
    // its scene is counted with the batch's that ran, so the count is there even if none of those did
    let ran = metric(&server, "pedcast_inference_seconds_count{model=\"si-pvi-conv\"}") - 1.0;
    assert!(ran < 20.0, "{ran} of 40 scenes ran after their client left");
    wait_for("the batch counted as 499", Duration::from_secs(5), || {
        metric_if_any(&server, "pedcast_requests_total{route=\"/v1/predict/batch\",model=\"none\",status=\"499\"").is_some_and(|n| n >= 1.0)
    });
}

#[test]
fn requests_whose_clients_hang_up_leave_no_gauge_up_and_are_counted() {
    let server = Server::start(&["--pool-size", "1"]);
    let scene = crowded("si-pvi-conv", 1).to_string();
    // all at once, so that on one inference slot most are still queued when their clients leave
    let connections: Vec<TcpStream> = (0..12).map(|_| post_raw(&server, "/v1/predict", &scene)).collect();
    std::thread::sleep(Duration::from_millis(100));
    drop(connections);
    // the /metrics request itself is the one in flight
    wait_for("in-flight gauge back to 1", Duration::from_secs(10), || metric(&server, "pedcast_requests_in_flight{transport=\"http\"}") == 1.0);
    wait_for("queue empty", Duration::from_secs(10), || metric(&server, "pedcast_queue_depth") == 0.0);
    let all = metric(&server, "pedcast_requests_total{route=\"/v1/predict\",");
    let closed = metric(&server, "pedcast_requests_total{route=\"/v1/predict\",model=\"none\",status=\"499\"");
    // none answered (every client left before its scene ran) is a series never emitted
    let answered = metric_if_any(&server, "pedcast_requests_total{route=\"/v1/predict\",model=\"si-pvi-conv\",status=\"200\"").unwrap_or(0.0);
    assert_eq!((closed + answered, all), (12.0, 12.0), "499: {closed}, 200: {answered}, every status: {all}");
    assert!(closed >= 1.0);
}

/// The same scene with the agents of every frame listed in another order.
fn shuffled(scene: &Value) -> Value {
    let mut out = scene.clone();
    for (k, frame) in out["frames"].as_array_mut().unwrap().iter_mut().enumerate() {
        let agents = frame["agents"].as_array_mut().unwrap();
        let n = agents.len().max(1);
        agents.rotate_left(k * 3 % n);
        if k % 2 == 0 {
            agents.reverse();
        }
    }
    out
}

fn by_id(forecast: &Value) -> std::collections::BTreeMap<String, Value> {
    forecast["pedestrians"].as_array().unwrap().iter().map(|p| (p["id"].to_string(), p.clone())).collect()
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn a_scene_over_the_cost_budget_is_refused_with_the_numbers() {
        // every shipped model: the message names all the neighbourhood models served, the recurrent one too
        let server = shared_shipped();
        let mut scene = synth(512, 512, 5, 2.5);
        scene["model"] = json!("si-pvi-conv");
        let (status, body) = post_json(&server.url("/v1/predict"), &scene);
        assert_error(status, &body, 422, "too_many_pairs");
        let message = body["error"]["message"].as_str().unwrap();
        assert!(message.contains("for model si-pvi-conv the scene has 524288 pairs (512 pedestrians × 1024 agents each looks at)"), "{message}");
        // the message names the neighbourhood models, which take the same scene, as a model without interactions does
        assert!(
            message.ends_with(
                "or use a neighbourhood model, which pairs each pedestrian with its nearest agents only (si-pvi-conv-vel-latent-k8, si-pvi-lstm-vel-k8)"
            ),
            "{message}"
        );
        for model in ["linear", "si-pvi-conv-vel-latent-k8"] {
            let mut plain = synth(512, 512, 5, 2.5);
            plain["model"] = json!(model);
            assert_eq!(post_json(&server.url("/v1/predict"), &plain).0, 200, "{model}");
        }
        let mut scene = synth(200, 40, 5, 2.5);
        scene["num_samples"] = json!(100);
        scene["model"] = json!("si-pvi-conv-vel-latent"); // named: a crowd that names no model goes to the crowd model
        let (status, body) = post_json(&server.url("/v1/predict"), &scene);
        assert_error(status, &body, 422, "scene_too_costly");
        let message = body["error"]["message"].as_str().unwrap();
        assert!(message.contains("4800000 pair-samples (100 samples × 48000 pairs)") && message.contains("si-pvi-conv-vel-latent-k8"), "{message}");
    }

    #[test]
    fn a_crowd_that_names_no_model_goes_to_the_crowd_model_and_the_answer_says_so() {
        let server = shared_shipped();
        let (default, crowd) = ("si-pvi-conv-vel-latent", "si-pvi-conv-vel-latent-k8");
        let ask = |n: usize, model: Option<&str>| {
            let mut scene = synth(n, n / 5, 3, 2.5);
            scene["seed"] = json!(11);
            if let Some(model) = model {
                scene["model"] = json!(model);
            }
            post_json(&server.url("/v1/predict"), &scene)
        };
        // more pedestrians than the default may take: answered by the crowd model, as if it had been named
        let (status, routed) = ask(500, None);
        assert_eq!(status, 200, "{routed}");
        assert_eq!((routed["model"].as_str(), routed["routed_from"].as_str()), (Some(crowd), Some(default)));
        let (status, named) = ask(500, Some(crowd));
        assert_eq!(status, 200);
        assert_eq!(named["pedestrians"], routed["pedestrians"]);
        assert!(named.get("routed_from").is_none(), "{}", named["routed_from"]);
        // the default named is the default: the crowd is refused, naming the crowd model
        let (status, body) = ask(500, Some(default));
        assert_error(status, &body, 422, "too_many_pairs");
        // from 65 pedestrians on (more than any DUT window), whatever the default could take
        for (n, answered_by) in [(64, default), (65, crowd)] {
            let (status, body) = ask(n, None);
            assert_eq!((status, body["model"].as_str()), (200, Some(answered_by)), "{n} pedestrians");
            assert_eq!(body.get("routed_from").is_some(), answered_by == crowd, "{n} pedestrians");
        }
        // and over gRPC
        let scene: pedcast::scene::PredictRequest = pedcast::wire::json::parse(synth(100, 20, 3, 2.5).to_string().as_bytes()).unwrap();
        let forecast = tokio::runtime::Runtime::new().unwrap().block_on(async {
            let client = pedcast::grpc::pb::predictor_client::PredictorClient::connect(server.grpc.clone()).await.expect("connect");
            client.max_decoding_message_size(64 << 20).predict(pedcast::grpc::from_core(&scene, "crowd")).await.expect("Predict").into_inner()
        });
        assert_eq!((forecast.model.as_str(), forecast.routed_from.as_str()), (crowd, default));
    }

    #[test]
    fn an_inference_past_its_deadline_is_stopped_and_answered() {
        let server = Local::start_shipped(&["--inference-timeout-ms", "100"]);
        let mut scene = synth(173, 0, 6, 2.5);
        scene["num_samples"] = json!(100);
        scene["model"] = json!("social-lstm");
        let started = Instant::now();
        let (status, body, headers) = post(&server.url("/v1/predict"), scene.to_string());
        assert_error(status, &body, 503, "inference_timeout");
        assert_eq!(headers.get("retry-after").map(|v| v.to_str().unwrap()), Some("1"));
        // stopped, not run to the end (which takes seconds)
        assert!(started.elapsed() < Duration::from_secs(3), "{:?}", started.elapsed());
        assert_eq!(post_json(&server.url("/v1/predict"), &synth(12, 6, 1, 2.5)).0, 200);
    }

    #[test]
    fn answers_do_not_depend_on_the_order_agents_are_listed_in() {
        let server = shared_shipped();
        for model in ["si-pvi-conv", "social-lstm", "si-pvi-lstm-vel"] {
            let mut scene = synth(12, 6, 3, 10.0);
            scene["model"] = json!(model);
            scene["seed"] = json!(11);
            let (s, a) = post_json(&server.url("/v1/predict"), &scene);
            let (t, b) = post_json(&server.url("/v1/predict"), &shuffled(&scene));
            assert_eq!((s, t), (200, 200));
            assert_eq!(by_id(&a), by_id(&b), "{model}");
            // answers still list pedestrians as the client did
            let ids = |f: &Value| f["pedestrians"].as_array().unwrap().iter().map(|p| p["id"].clone()).collect::<Vec<_>>();
            let listed: Vec<Value> =
                scene["frames"][0]["agents"].as_array().unwrap().iter().filter(|a| a["type"] == "pedestrian").map(|a| a["id"].clone()).collect();
            assert_eq!(ids(&a), listed);
        }
    }

    #[test]
    fn timestamps_in_another_unit_and_long_gaps_are_not_taken_at_face_value() {
        let server = shared();
        let url = server.url("/v1/predict");
        let scene = synth(3, 1, 2, 2.5);
        let retime = |f: &dyn Fn(f64) -> f64| {
            let mut s = scene.clone();
            for frame in s["frames"].as_array_mut().unwrap() {
                frame["t"] = json!(f(frame["t"].as_f64().unwrap()));
            }
            s
        };
        let (status, body) = post_json(&url, &retime(&|t| (1.7e9 + t) * 1e9));
        assert_error(status, &body, 422, "timestamp_out_of_range");
        assert!(body["error"]["message"].as_str().unwrap().contains("nanoseconds"), "{body}");
        let (status, body) = post_json(&url, &retime(&|t| t * 1000.0));
        assert_error(status, &body, 422, "time_unit_suspect");
        let (status, body) = post_json(&url, &retime(&|t| t * 1e300));
        assert_error(status, &body, 422, "timestamp_out_of_range");
        // a pedestrian seen 2.8 s before t0 and at t0 only
        let gap = json!({"seed": 1, "frames": [
            {"t": 0.0, "agents": [{"id": 1, "type": "pedestrian", "x": 0.0, "y": 0.0}]},
            {"t": 2.8, "agents": [{"id": 1, "type": "pedestrian", "x": 2.8, "y": 0.0}]}]});
        let (status, body) = post_json(&url, &gap);
        assert_eq!(status, 200, "{body}");
        assert_eq!(body["skipped"][0]["reason"], "too_few_observed_steps", "{body}");
        let bridged = Local::start(&["--max-gap-s", "3"]);
        let (status, body) = post_json(&bridged.url("/v1/predict"), &gap);
        assert_eq!(status, 200, "{body}");
        assert_eq!(body["pedestrians"][0]["observed_steps"], 2, "{body}");
        let (status, body) = post_json(&url, &json!({"frames": [{"t": 0.0, "agents": []}, {"t": 1.0, "agents": []}]}));
        assert_error(status, &body, 422, "insufficient_history");
        assert_eq!(body["error"]["details"][0]["reason"], "must be at most t0 - 2.8 s");
    }

    #[test]
    fn oversized_request_ids_are_replaced_and_the_answer_says_so() {
        let server = shared();
        let long = "x".repeat(400 * 1024);
        let resp = client().get(server.url("/healthz")).header("x-request-id", &long).send().expect("answered");
        assert_eq!(resp.status().as_u16(), 200);
        let id = resp.headers().get("x-request-id").expect("an id").to_str().unwrap().to_string();
        assert!(id.len() <= 128 && id != long);
        assert!(resp.headers().get("x-request-id-replaced").is_some());
        let resp = client().get(server.url("/healthz")).header("x-request-id", "trace-42").send().expect("answered");
        assert_eq!(resp.headers().get("x-request-id").unwrap(), "trace-42");
        assert!(resp.headers().get("x-request-id-replaced").is_none());
    }
}
