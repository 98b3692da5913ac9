//! The gRPC API against the real server (ephemeral ports, real models, real ONNX Runtime): a forecast per
//! shipped model, REST/gRPC equivalence, errors with the REST paths and reasons, message size limits, a stream
//! of 1,000 requests with bad ones, cancellation of a stream, health through start-up and drain, reflection.

use crate::common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use pedcast::grpc::pb::{self, predictor_client::PredictorClient};
use prost::Message;
use serde_json::{json, Value};
use tonic::transport::Channel;
use tonic::Code;
use tonic_types::{ErrorDetails, StatusExt};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

async fn connect(addr: &str) -> PredictorClient<Channel> {
    PredictorClient::connect(addr.to_string()).await.expect("connect").max_decoding_message_size(64 << 20)
}

/// A JSON scene (REST body) as a gRPC request, through the library's own client-side conversion.
fn request(scene: &Value, request_id: &str) -> pb::PredictRequest {
    let req: pedcast::scene::PredictRequest = pedcast::wire::json::parse(scene.to_string().as_bytes()).expect("scene parses");
    pedcast::grpc::from_core(&req, request_id)
}

fn last_position(scene: &Value, id: &str) -> [f64; 2] {
    let last = scene["frames"].as_array().unwrap().last().unwrap();
    let a = last["agents"].as_array().unwrap().iter().find(|a| a["id"] == json!(id)).expect("in the last frame");
    [a["x"].as_f64().unwrap(), a["y"].as_f64().unwrap()]
}

/// (reason of the ErrorInfo, [(field, description)] of the BadRequest) of a status.
fn error_parts(details: &ErrorDetails) -> (String, Vec<(String, String)>) {
    let reason = details.error_info().map(|i| i.reason.clone()).unwrap_or_default();
    let violations = details.bad_request().map(|b| b.field_violations.iter().map(|v| (v.field.clone(), v.description.clone())).collect()).unwrap_or_default();
    (reason, violations)
}

/// (code, [(path, reason)]) of a REST error body.
fn rest_parts(body: &Value) -> (String, Vec<(String, String)>) {
    let details = body["error"]["details"].as_array().cloned().unwrap_or_default();
    (
        body["error"]["code"].as_str().unwrap().to_string(),
        details.iter().map(|d| (d["path"].as_str().unwrap().to_string(), d["reason"].as_str().unwrap().to_string())).collect(),
    )
}

fn metric(text: &str, name_and_labels: &str) -> Option<f64> {
    text.lines().find(|l| l.starts_with(name_and_labels) && l[name_and_labels.len()..].starts_with(' ')).and_then(|l| l.rsplit(' ').next()?.parse().ok())
}

/// Bad scenes, each with the REST code it must share: (scene, REST status, gRPC code).
fn bad_scenes() -> Vec<(&'static str, Value, u16, Code)> {
    let good = synth(3, 1, 3, 2.5);
    let mut v = Vec::new();
    let mut s = good.clone();
    s["frames"][2]["agents"][1]["x"] = json!(2e5);
    v.push(("coordinate", s, 422, Code::InvalidArgument));
    let mut s = good.clone();
    let dup = s["frames"][1]["agents"][0].clone();
    s["frames"][1]["agents"].as_array_mut().unwrap().push(dup);
    v.push(("duplicate", s, 422, Code::InvalidArgument));
    let mut s = good.clone();
    s["frames"][4]["t"] = json!(0.5);
    v.push(("timestamps", s, 422, Code::InvalidArgument));
    let mut s = good.clone();
    s["num_samples"] = json!(0);
    v.push(("num_samples", s, 422, Code::InvalidArgument));
    let mut s = good.clone();
    s["frames"].as_array_mut().unwrap().drain(0..4);
    v.push(("history", s, 422, Code::InvalidArgument));
    let mut s = good.clone();
    s["frames"] = json!([]);
    v.push(("no_frames", s, 422, Code::InvalidArgument));
    let mut s = good;
    s["model"] = json!("no-such-model");
    v.push(("unknown_model", s, 404, Code::NotFound));
    v
}

#[test]
fn a_panicking_handler_is_answered_internal_and_the_connection_stays_up() {
    let server = Server::start(&["--debug-routes"]);
    let rt = rt();
    let mut client = rt.block_on(connect(&server.grpc));
    let err = rt.block_on(client.predict(request(&synth(3, 1, 3, 2.5), "debug-panic"))).expect_err("panics");
    assert_eq!(err.code(), Code::Internal, "{err:?}");
    assert_eq!(err.message(), "internal error: the server hit a bug; it has been logged");
    assert_eq!(error_parts(&err.get_error_details()).0, "internal");
    // the same connection goes on
    assert_eq!(rt.block_on(client.predict(request(&synth(3, 1, 3, 2.5), "after"))).expect("served").into_inner().request_id, "after");
    std::thread::sleep(Duration::from_millis(200));
    let logs = server.log_lines().join("\n");
    assert!(logs.contains("gRPC handler panicked") && logs.contains("panic requested through the debug hook"), "{logs}");
}

#[test]
fn a_stream_of_1000_requests_with_bad_ones_answers_each_in_order() {
    let server = Server::start(&[]);
    let rt = rt();
    let mut client = rt.block_on(connect(&server.grpc));
    let bad = bad_scenes();
    let mut good = synth(4, 2, 9, 2.5);
    good["model"] = json!("linear");
    good["num_samples"] = json!(5);
    let mut reqs = Vec::new();
    let mut want_err: Vec<Option<(Code, &str)>> = Vec::new();
    for i in 0..1000 {
        if i % 7 == 3 {
            let (what, scene, _, code) = &bad[i % bad.len()];
            reqs.push(request(scene, &format!("r{i}")));
            want_err.push(Some((*code, what)));
        } else {
            let mut s = good.clone();
            s["seed"] = json!(i);
            reqs.push(request(&s, &format!("r{i}")));
            want_err.push(None);
        }
    }
    let started = Instant::now();
    let answers: Vec<pb::PredictResponse> = rt.block_on(async {
        let mut stream = client.predict_stream(tokio_stream::iter(reqs.clone())).await.expect("stream").into_inner();
        let mut out = Vec::new();
        while let Some(a) = stream.message().await.expect("stream goes on") {
            out.push(a);
        }
        out
    });
    eprintln!("1000 stream messages in {:?}", started.elapsed());
    assert_eq!(answers.len(), 1000);
    let mut errors = 0;
    for (i, (a, want)) in answers.iter().zip(&want_err).enumerate() {
        assert_eq!(a.request_id, format!("r{i}"), "out of order");
        match want {
            Some((code, what)) => {
                errors += 1;
                let e = a.error.as_ref().unwrap_or_else(|| panic!("r{i} ({what}) should fail"));
                assert_eq!(e.code, *code as i32, "r{i} {what}: {e:?}");
                assert!(!e.message.is_empty());
                let status = tonic::Status::with_details(Code::from_i32(e.code), e.message.clone(), e.encode_to_vec().into());
                let (reason, violations) = error_parts(&status.get_error_details());
                assert!(!reason.is_empty() && !violations.is_empty(), "r{i} {what}");
                assert!(a.pedestrians.is_empty() && a.model.is_empty());
            }
            None => {
                assert!(a.error.is_none(), "r{i}: {:?}", a.error);
                assert_eq!((a.seed, a.pedestrians.len()), (i as u64, 4));
                assert_eq!(a.pedestrians[0].samples.len(), 5 * 24);
            }
        }
    }
    assert_eq!(errors, want_err.iter().filter(|e| e.is_some()).count());
    // The stream's answer for a request is the unary answer for it.
    assert!(want_err[11].is_none());
    let unary = rt.block_on(client.predict(reqs[11].clone())).unwrap().into_inner();
    assert_eq!(unary, answers[11]);
    let (_, text, _) = get(&server.url("/metrics"));
    let ok = metric(&text, r#"pedcast_requests_total{route="/pedcast.v1.Predictor/PredictStream",model="linear",status="Ok",transport="grpc"}"#);
    assert_eq!(ok, Some((1000 - errors) as f64), "{text}");
}

/// Heavy scenes for one inference slot: social-stgcnn (or the last model), 150 pedestrians, 100 samples.
fn heavy() -> pb::PredictRequest {
    let mut heavy = synth(150, 40, 4, 2.5);
    heavy["num_samples"] = json!(100);
    let models = shipped_models();
    heavy["model"] = json!(if models.iter().any(|m| m == "social-stgcnn") { "social-stgcnn" } else { models.last().unwrap() });
    request(&heavy, "heavy")
}

#[test]
fn overload_is_resource_exhausted_with_retry_info_not_a_hang() {
    let server = Server::start(&["--pool-size", "1", "--queue-capacity", "0", "--queue-timeout-ms", "200"]);
    let rt = rt();
    let client = rt.block_on(connect(&server.grpc));
    let started = Instant::now();
    let results: Vec<Result<pb::PredictResponse, tonic::Status>> = rt.block_on(async {
        let calls: Vec<_> = (0..8)
            .map(|i| {
                let mut c = client.clone();
                let mut r = heavy();
                r.request_id = format!("o{i}");
                tokio::spawn(async move { c.predict(r).await.map(|r| r.into_inner()) })
            })
            .collect();
        let mut out = Vec::new();
        for c in calls {
            out.push(c.await.unwrap());
        }
        out
    });
    assert!(started.elapsed() < Duration::from_secs(100), "took {:?}", started.elapsed());
    let ok = results.iter().filter(|r| r.is_ok()).count();
    assert!(ok >= 1, "nothing served: {results:?}");
    let refused: Vec<&tonic::Status> = results.iter().filter_map(|r| r.as_ref().err()).collect();
    assert!(!refused.is_empty(), "no call was refused under overload");
    for err in refused {
        assert_eq!(err.code(), Code::ResourceExhausted, "{err:?}");
        let details = err.get_error_details();
        assert_eq!(details.error_info().map(|i| i.reason.as_str()), Some("overloaded"));
        assert_eq!(details.retry_info().and_then(|r| r.retry_delay), Some(Duration::from_secs(1)));
    }
    let (_, text, _) = get(&server.url("/metrics"));
    assert!(text.contains(r#"status="ResourceExhausted",transport="grpc""#), "{text}");
}

/// A stream with many heavy scenes queued; once the client cancels it, its queued work is dropped: the gauges
/// return to zero in about the time of the one inference running, not of the queue, and Predict is served.
#[test]
fn cancelling_a_stream_mid_way_frees_its_work() {
    let server = Server::start(&["--pool-size", "1", "--queue-capacity", "64", "--queue-timeout-ms", "120000", "--grpc-stream-window", "16"]);
    let rt = rt();
    let mut client = rt.block_on(connect(&server.grpc));
    let heavy = heavy();
    let metrics = || get(&server.url("/metrics")).1;
    let gauges = |text: &str| {
        (
            // absent is not 0: a gauge renamed or never set fails here rather than passing the wait below at once
            metric(text, "pedcast_queue_depth").expect("pedcast_queue_depth in /metrics"),
            metric(text, "pedcast_inferences_running").expect("pedcast_inferences_running in /metrics"),
            metric(text, r#"pedcast_requests_in_flight{transport="grpc"}"#).expect("pedcast_requests_in_flight in /metrics"),
        )
    };
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::PredictRequest>(1000);
    for i in 0..200 {
        let mut r = heavy.clone();
        r.request_id = format!("h{i}");
        tx.try_send(r).unwrap();
    }
    // A client cancels a bidirectional call by ending its request stream and dropping the response stream
    // (h2 then resets the stream: RST_STREAM CANCEL), as grpcio's `call.cancel()` does at once.
    let (cancel_tx, cancel_rx) = tokio::sync::oneshot::channel::<()>();
    let requests = futures_util::StreamExt::take_until(tokio_stream::wrappers::ReceiverStream::new(rx), cancel_rx);
    let mut answers = rt.block_on(client.predict_stream(requests)).expect("stream").into_inner();
    let t = Instant::now();
    let first = rt.block_on(answers.message()).expect("first").expect("some");
    let one = t.elapsed();
    assert_eq!(first.request_id, "h0");
    assert!(first.error.is_none(), "{:?}", first.error);
    let deadline = Instant::now() + Duration::from_secs(30);
    while gauges(&metrics()).0 < 10.0 {
        assert!(Instant::now() < deadline, "the stream never queued its work: {:?}", gauges(&metrics()));
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(answers);
    let _ = cancel_tx.send(());
    let cancelled = Instant::now();
    loop {
        let g = gauges(&metrics());
        if g == (0.0, 0.0, 0.0) {
            break;
        }
        // 10 queued heavy scenes would take 10 × `one` to run; freed work takes at most the one running.
        assert!(cancelled.elapsed() < one * 3 + Duration::from_secs(1), "work not freed after {:?} (one scene {one:?}): {g:?}", cancelled.elapsed());
        std::thread::sleep(Duration::from_millis(10));
    }
    eprintln!("one heavy scene {one:?}; freed {:?} after cancellation", cancelled.elapsed());
    let t = Instant::now();
    let served = rt.block_on(client.predict(request(&synth(3, 1, 1, 2.5), "after"))).expect("served after cancellation");
    assert_eq!(served.into_inner().request_id, "after");
    assert!(t.elapsed() < one * 2, "a small scene waited {:?} behind the cancelled work", t.elapsed());
}

/// `pedcast serve` with its models loading for `load_delay_ms` longer: the child, its REST and gRPC addresses
/// (from the "ports reserved" line, before the models load) and its later log lines.
struct SlowStart {
    child: std::process::Child,
    guard: KillOnDrop,
    http: String,
    grpc: String,
    lines: std::sync::mpsc::Receiver<String>,
}

fn start_slow_loading(load_delay_ms: u64, extra: &[&str]) -> SlowStart {
    let mut child = Command::new(bin())
        .args(["serve", "--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0", "--debug-load-delay-ms", &load_delay_ms.to_string()])
        .args(extra)
        .arg("--models-dir")
        .arg(root().join("models"))
        .arg("--ort-lib")
        .arg(ort_lib())
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let guard = KillOnDrop(child.id() as i32);
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let field = |line: &str, key: &str| line.split_whitespace().find_map(|w| w.strip_prefix(key)).map(|v| v.trim_matches('"').to_string());
    let (http, grpc) = loop {
        let line = lines.next().expect("a log line").unwrap();
        if line.contains("ports reserved") {
            break (field(&line, "http=").expect("http="), field(&line, "grpc=").expect("grpc="));
        }
    };
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || lines.map_while(Result::ok).for_each(|l| drop(tx.send(l))));
    SlowStart { child, guard, http, grpc, lines: rx }
}

fn wait_exit(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(Instant::now() < deadline, "did not exit within {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A replica that is still loading its models must not take work it cannot do: both ports are bound at the start
/// (a clash fails it at once) but refuse connections, which a client or a load balancer retries elsewhere at once,
/// until the models are loaded; then health is SERVING, and NOT_SERVING again from SIGTERM on.
#[test]
fn ports_refuse_connections_while_models_load_then_serve_and_health_turns_not_serving_while_draining() {
    use tonic_health::pb::{health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest};
    let mut start = start_slow_loading(3000, &["--drain-delay-s", "1.5"]);
    for addr in [&start.http, &start.grpc] {
        let err = std::net::TcpStream::connect(addr).expect_err("a connection during the start-up");
        assert_eq!(err.kind(), std::io::ErrorKind::ConnectionRefused, "{addr}: {err}");
    }
    let deadline = Instant::now() + Duration::from_secs(120);
    while !start.lines.recv_timeout(Duration::from_secs(1)).is_ok_and(|l| l.contains("listening on http://")) {
        assert!(Instant::now() < deadline, "never ready");
    }
    let grpc = format!("http://{}", start.grpc);
    let rt = rt();
    rt.block_on(async {
        let channel = Channel::from_shared(grpc).unwrap().connect().await.expect("gRPC accepts once ready");
        let mut health = HealthClient::new(channel.clone());
        async fn status(health: &mut HealthClient<Channel>, service: &str) -> Result<i32, tonic::Status> {
            health.check(HealthCheckRequest { service: service.to_string() }).await.map(|r| r.into_inner().status)
        }
        for svc in ["", "pedcast.v1.Predictor"] {
            assert_eq!(status(&mut health, svc).await.unwrap(), ServingStatus::Serving as i32, "{svc} once accepting");
        }
        assert_eq!(status(&mut health, "no.such.Service").await.unwrap_err().code(), Code::NotFound);
        let mut client = PredictorClient::new(channel.clone());
        assert!(client.predict(request(&synth(3, 1, 1, 2.5), "ready")).await.is_ok());

        unsafe { libc::kill(start.guard.0, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(1);
        loop {
            if status(&mut health, "").await.unwrap() == ServingStatus::NotServing as i32 {
                break;
            }
            assert!(Instant::now() < deadline, "health stayed SERVING after SIGTERM");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert_eq!(status(&mut health, "pedcast.v1.Predictor").await.unwrap(), ServingStatus::NotServing as i32);
        // still answering during the drain delay
        assert!(client.predict(request(&synth(3, 1, 1, 2.5), "draining")).await.is_ok());
    });
    let status = wait_exit(&mut start.child, Duration::from_secs(30));
    assert!(status.success(), "{status:?}");
}

/// SIGTERM while the models load: nothing to drain, so the process exits 0 at once instead of loading first.
#[test]
fn a_stop_during_model_loading_exits_zero_without_waiting_for_the_load() {
    let mut start = start_slow_loading(60_000, &[]);
    let t = Instant::now();
    unsafe { libc::kill(start.guard.0, libc::SIGTERM) };
    let status = wait_exit(&mut start.child, Duration::from_secs(10));
    assert!(status.success(), "{status:?}");
    assert!(t.elapsed() < Duration::from_secs(5), "exit took {:?}", t.elapsed());
}

#[test]
fn calls_in_flight_finish_after_sigterm_and_the_process_exits_zero() {
    let mut server = Server::start(&["--pool-size", "1", "--queue-timeout-ms", "60000"]);
    let rt = rt();
    let client = rt.block_on(connect(&server.grpc));
    let calls: Vec<_> = (0..4)
        .map(|i| {
            let mut c = client.clone();
            let mut r = heavy();
            r.request_id = format!("f{i}");
            rt.spawn(async move { c.predict(r).await.map(|r| r.into_inner().request_id) })
        })
        .collect();
    // all four have arrived (one running, three queued) before the signal
    let deadline = Instant::now() + Duration::from_secs(30);
    while metric(&get(&server.url("/metrics")).1, r#"pedcast_requests_in_flight{transport="grpc"}"#) != Some(4.0) {
        assert!(Instant::now() < deadline, "the calls never arrived");
        std::thread::sleep(Duration::from_millis(10));
    }
    server.terminate();
    for (i, call) in calls.into_iter().enumerate() {
        assert_eq!(rt.block_on(call).unwrap().expect("finished after SIGTERM"), format!("f{i}"));
    }
    let status = server.wait_exit(Duration::from_secs(30)).expect("exited");
    assert!(status.success(), "{status:?}");
}

/// A stream its client keeps open must not hold a draining replica until the drain timeout: when the listener
/// closes, the stream answers what it has read and ends UNAVAILABLE, so that the client opens a new one elsewhere.
#[test]
fn an_open_stream_ends_unavailable_when_the_drain_closes_the_listener() {
    let mut server = Server::start(&["--drain-delay-s", "0.5", "--drain-timeout-s", "30"]);
    let rt = rt();
    let mut client = rt.block_on(connect(&server.grpc));
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    let mut answers = rt.block_on(client.predict_stream(tokio_stream::wrappers::ReceiverStream::new(rx))).expect("stream").into_inner();
    for i in 0..3 {
        tx.try_send(request(&synth(3, 1, i, 2.5), &format!("s{i}"))).unwrap();
        let answer = rt.block_on(answers.message()).expect("an answer").expect("some");
        assert_eq!((answer.request_id.as_str(), answer.error.is_none()), (format!("s{i}").as_str(), true));
    }
    let t = Instant::now();
    server.terminate();
    // the client neither sends nor half-closes: only the server can end this stream
    let ended = rt.block_on(async { tokio::time::timeout(Duration::from_secs(10), answers.message()).await }).expect("the stream ended within 10 s");
    let status = ended.expect_err("the stream ends with a status, not an answer");
    assert_eq!(status.code(), Code::Unavailable, "{status:?}");
    assert!(status.message().contains("shutting down"), "{status:?}");
    drop(tx);
    let exit = server.wait_exit(Duration::from_secs(10)).expect("exited well before the 30 s drain timeout");
    assert!(exit.success(), "{exit:?}");
    eprintln!("stream ended and process exited {:?} after SIGTERM", t.elapsed());
}

/// A call on a connection that the kernel completed while the listener was open is answered, even when the
/// connection is still in the accept queue as the listener closes. Closing a listener resets what its queue holds,
/// and behind nginx (a connection per call) that was a call sent and lost: nginx cannot retry a gRPC call once it
/// has written it. `--max-connections 1` keeps the second connection in the queue, its call sent, until the drain.
#[test]
fn a_call_in_the_accept_queue_when_the_listener_closes_is_answered_not_reset() {
    let mut server = Server::start(&["--max-connections", "1", "--drain-delay-s", "0.3", "--drain-timeout-s", "20"]);
    let rt = rt();
    rt.block_on(async {
        let mut holder = connect(&server.grpc).await;
        holder.predict(request(&synth(3, 1, 1, 2.5), "holder")).await.expect("the first connection is served");
        // The TCP handshake and the HTTP/2 preface need no accept: the call waits in the kernel.
        let mut queued = connect(&server.grpc).await;
        let call = tokio::spawn(async move { queued.predict(request(&synth(3, 1, 2, 2.5), "queued")).await });
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(!call.is_finished(), "a second connection was served with --max-connections 1");
        server.terminate();
        // The holder gets GOAWAY and goes; the queued connection then gets its slot.
        let answer = tokio::time::timeout(Duration::from_secs(20), call).await.expect("answered within 20 s").expect("joined");
        let answer = answer.expect("the queued call is answered, not reset").into_inner();
        assert_eq!((answer.request_id.as_str(), answer.pedestrians.len()), ("queued", 3));
        drop(holder);
    });
    let exit = server.wait_exit(Duration::from_secs(20)).expect("exited");
    assert!(exit.success(), "{exit:?}");
}

struct KillOnDrop(i32);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        unsafe { libc::kill(self.0, libc::SIGKILL) };
    }
}

/// The tests that need no process boundary: `make check` runs these (`cargo test ... in_process::`).
mod in_process {
    use super::*;

    #[test]
    fn every_shipped_model_forecasts_over_grpc_and_list_models_agrees_with_rest() {
        let server = shared_shipped();
        let rt = rt();
        let scene = synth(12, 6, 11, 2.5);
        let (_, rest_list, _) = get(&server.url("/v1/models"));
        let rest_list: Value = serde_json::from_str(&rest_list).unwrap();
        rt.block_on(async {
            let mut client = connect(&server.grpc).await;
            let list = client.list_models(pb::ListModelsRequest {}).await.expect("ListModels").into_inner();
            assert_eq!(list.default_model, rest_list["default"].as_str().unwrap());
            // where crowds that name no model go, as GET /v1/models says
            assert_eq!((list.crowd_model.as_str(), list.crowd_above_pedestrians as u64), ("si-pvi-conv-vel-latent-k8", 64));
            assert_eq!(rest_list["crowd"], serde_json::json!({"model": "si-pvi-conv-vel-latent-k8", "above_pedestrians": 64}));
            let names: Vec<String> = list.models.iter().map(|m| m.name.clone()).collect();
            assert_eq!(names, shipped_models());
            for (info, rest) in list.models.iter().zip(rest_list["models"].as_array().unwrap()) {
                assert_eq!(info.version, rest["version"].as_str().unwrap());
                assert_eq!(info.stochastic, rest["stochastic"].as_bool().unwrap());
                assert_eq!(info.use_for, rest["use_for"].as_str().unwrap());
                assert_eq!((info.obs_len, info.pred_len, info.dt), (8, 12, 0.4));
                let neighbours = (rest["neighbours"].as_u64().unwrap() as u32, rest["vehicle_neighbours"].as_u64().unwrap() as u32);
                assert_eq!((info.neighbours, info.vehicle_neighbours), neighbours);
                assert_eq!(info.batch_exact, rest["batch_exact"].as_bool().unwrap());
            }
            let k8 = list.models.iter().find(|m| m.name == "si-pvi-conv-vel-latent-k8").expect("the neighbourhood model");
            // batched by default where models/batching.json was measured on this kind of CPU (tests/it/execution.rs)
            let table = pedcast::engine::batching::BatchingTable::read(&root().join("models")).expect("models/batching.json");
            assert_eq!((k8.neighbours, k8.vehicle_neighbours, k8.batch_exact), (8, 8, table.measured_here() && table.models[&k8.name].exact));
            for info in &list.models {
                let mut req = request(&scene, &format!("happy-{}", info.name));
                req.model = info.name.clone();
                let resp = client.predict(req).await.unwrap_or_else(|s| panic!("{}: {s:?}", info.name)).into_inner();
                assert_eq!(resp.request_id, format!("happy-{}", info.name));
                assert_eq!((resp.model.as_str(), resp.model_version.as_str()), (info.name.as_str(), info.version.as_str()));
                assert_eq!((resp.num_samples, resp.dt, resp.t0), (20, 0.4, 1000.0));
                assert_eq!(resp.horizon.len(), 12);
                assert!(resp.error.is_none());
                assert_eq!(resp.pedestrians.len(), 12, "{}", info.name);
                for p in &resp.pedestrians {
                    assert_eq!(p.observed_steps, 8);
                    assert_eq!(p.mean.len(), 12 * 2);
                    assert_eq!(p.samples.len(), 20 * 12 * 2);
                    let [x0, y0] = last_position(&scene, &p.id);
                    for (i, pt) in p.samples.chunks(2).enumerate() {
                        let k = i % 12;
                        let d = ((pt[0] as f64 - x0).powi(2) + (pt[1] as f64 - y0).powi(2)).sqrt();
                        assert!(pt[0].is_finite() && pt[1].is_finite());
                        assert!(d < 2.0 + 4.0 * 0.4 * (k + 1) as f64, "{}: {} step {k} is {d:.1} m away", info.name, p.id);
                    }
                    let samples: Vec<&[f32]> = p.samples.chunks(24).collect();
                    if !info.stochastic {
                        assert!(samples.iter().all(|s| s == &samples[0]), "{} is deterministic", info.name);
                    }
                }
                if info.stochastic {
                    let s: Vec<&[f32]> = resp.pedestrians[0].samples.chunks(24).collect();
                    assert!(s.iter().any(|x| x != &s[0]), "{} is stochastic, its samples must differ", info.name);
                }
            }
        });
    }

    /// REST answers JSON numbers (f64, rounded to 0.1 mm); gRPC answers float32. Each gRPC float must be exactly the
    /// REST number converted to the nearest f32, and every other field must be equal.
    #[test]
    fn rest_and_grpc_give_identical_forecasts_for_the_same_scene_model_and_seed() {
        let server = shared_shipped();
        let rt = rt();
        let mut scene = synth(12, 6, 21, 10.0);
        scene["seed"] = json!(987654321u64);
        scene["num_samples"] = json!(7);
        // a cyclist, to compare `skipped` too
        let last = scene["frames"].as_array_mut().unwrap().last_mut().unwrap();
        last["agents"].as_array_mut().unwrap().push(json!({"id": "bike-1", "type": "cyclist", "x": 1.0, "y": 2.0}));
        let mut client = rt.block_on(connect(&server.grpc));
        for model in shipped_models() {
            let mut req = scene.clone();
            req["model"] = json!(model);
            let (status, rest) = post_json(&server.url("/v1/predict"), &req);
            assert_eq!(status, 200, "{rest}");
            let g = rt.block_on(client.predict(request(&req, "eq"))).expect("Predict").into_inner();
            assert_eq!(g.model, rest["model"].as_str().unwrap());
            assert_eq!(g.model_version, rest["model_version"].as_str().unwrap());
            assert_eq!(g.seed, 987654321);
            assert_eq!(json!(g.seed), rest["seed"]);
            assert_eq!(json!(g.num_samples), rest["num_samples"]);
            assert_eq!(json!(g.dt), rest["dt"]);
            assert_eq!(json!(g.t0), rest["t0"]);
            assert_eq!(json!(g.horizon), rest["horizon"]);
            let skipped: Vec<Value> =
                g.skipped.iter().map(|s| json!({"id": s.id, "type": pb::AgentType::try_from(s.r#type).unwrap().as_str_name(), "reason": s.reason})).collect();
            assert_eq!(skipped, vec![json!({"id": "bike-1", "type": "AGENT_TYPE_CYCLIST", "reason": "unsupported_type"})]);
            assert_eq!(rest["skipped"][0]["reason"], "unsupported_type");
            let peds = rest["pedestrians"].as_array().unwrap();
            assert_eq!(g.pedestrians.len(), peds.len());
            for (gp, rp) in g.pedestrians.iter().zip(peds) {
                assert_eq!(json!(gp.id), rp["id"]);
                assert_eq!(json!(gp.observed_steps), rp["observed_steps"]);
                let flat = |v: &Value| -> Vec<f32> {
                    let mut out = Vec::new();
                    fn walk(v: &Value, out: &mut Vec<f32>) {
                        match v {
                            Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
                            x => out.push(x.as_f64().unwrap() as f32),
                        }
                    }
                    walk(v, &mut out);
                    out
                };
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&gp.mean), bits(&flat(&rp["mean"])), "{model} {}", gp.id);
                assert_eq!(gp.samples.len(), 7 * 12 * 2);
                assert_eq!(bits(&gp.samples), bits(&flat(&rp["samples"])), "{model} {}", gp.id);
            }
        }
    }

    /// A request id over REST's limit is refused (INVALID_ARGUMENT at `request_id`), not replaced as REST's header
    /// is: in a stream the error answer carries the id as sent, in its place between its neighbours' answers.
    #[test]
    fn a_request_id_over_the_limit_is_invalid_argument_and_a_stream_answers_it_under_its_own_id() {
        let server = shared();
        let rt = rt();
        let limit = pedcast::validate::MAX_REQUEST_ID_LEN;
        let (at_limit, over) = ("a".repeat(limit), "b".repeat(limit + 1));
        let scene = synth(3, 1, 1, 2.5);
        rt.block_on(async {
            let mut client = connect(&server.grpc).await;
            let answer = client.predict(request(&scene, &at_limit)).await.expect("an id at the limit is served");
            assert_eq!(answer.into_inner().request_id, at_limit);
            let err = client.predict(request(&scene, &over)).await.expect_err("an id over the limit");
            assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
            let (reason, violations) = error_parts(&err.get_error_details());
            assert_eq!(reason, "invalid_request");
            assert_eq!(violations.len(), 1, "{violations:?}");
            assert_eq!(violations[0].0, "request_id");
            assert!(violations[0].1.contains(&format!("{} bytes, more than the limit of {limit}", limit + 1)), "{violations:?}");
            let reqs = vec![request(&scene, "before"), request(&scene, &over), request(&scene, "after")];
            let mut stream = client.predict_stream(tokio_stream::iter(reqs)).await.expect("stream").into_inner();
            let mut answers = Vec::new();
            while let Some(a) = stream.message().await.expect("the stream goes on") {
                answers.push((a.request_id.clone(), a.error.map(|e| e.code)));
            }
            assert_eq!(answers, vec![("before".into(), None), (over.clone(), Some(Code::InvalidArgument as i32)), ("after".into(), None)]);
        });
    }

    #[test]
    fn errors_carry_the_rest_codes_paths_and_reasons() {
        let server = shared();
        let rt = rt();
        let mut client = rt.block_on(connect(&server.grpc));
        for (what, scene, http_status, code) in bad_scenes() {
            let (status, body) = post_json(&server.url("/v1/predict"), &scene);
            assert_eq!(status, http_status, "{what}: {body}");
            let err = rt.block_on(client.predict(request(&scene, what))).expect_err(what);
            assert_eq!(err.code(), code, "{what}: {err:?}");
            assert_eq!(err.message(), body["error"]["message"].as_str().unwrap(), "{what}");
            let (reason, violations) = error_parts(&err.get_error_details());
            let (rest_code, rest_details) = rest_parts(&body);
            assert_eq!(reason, rest_code, "{what}");
            assert!(!violations.is_empty(), "{what}: no BadRequest");
            assert_eq!(violations, rest_details, "{what}");
        }
        // An unspecified agent type is the REST unknown_agent_type, at the same path.
        let mut req = request(&synth(3, 1, 3, 2.5), "type");
        req.frames[5].agents[2].r#type = pb::AgentType::Unspecified.into();
        let err = rt.block_on(client.predict(req.clone())).expect_err("unspecified type");
        assert_eq!(err.code(), Code::InvalidArgument);
        assert_eq!(
            error_parts(&err.get_error_details()),
            ("unknown_agent_type".into(), vec![("frames[5].agents[2].type".into(), "must be pedestrian, vehicle, cyclist or other".into())])
        );
        req.frames[5].agents[2].r#type = 42;
        let err = rt.block_on(client.predict(req)).expect_err("unknown enum value");
        assert_eq!(error_parts(&err.get_error_details()).0, "unknown_agent_type");
        // NaN, which JSON cannot carry but protobuf can
        let mut req = request(&synth(3, 1, 3, 2.5), "nan");
        req.frames[6].agents[1].y = f64::NAN;
        let err = rt.block_on(client.predict(req)).expect_err("NaN");
        assert_eq!(err.code(), Code::InvalidArgument);
        assert_eq!(error_parts(&err.get_error_details()), ("non_finite_number".into(), vec![("frames[6].agents[1].y".into(), "must be finite".into())]));
        // bytes that are not a PredictRequest: `frames` (field 5) sent as a varint
        #[derive(Clone, PartialEq, prost::Message)]
        struct NotARequest {
            #[prost(uint64, tag = "5")]
            frames: u64,
        }
        let err = rt.block_on(async {
            let channel = Channel::from_shared(server.grpc.clone()).unwrap().connect().await.unwrap();
            let mut raw = tonic::client::Grpc::new(channel);
            raw.ready().await.unwrap();
            let codec = tonic_prost::ProstCodec::<NotARequest, pb::PredictResponse>::default();
            raw.unary(tonic::Request::new(NotARequest { frames: 7 }), "/pedcast.v1.Predictor/Predict".parse().unwrap(), codec).await
        });
        let err = err.expect_err("undecodable");
        assert_eq!(err.code(), Code::Internal, "{err:?}");
        assert!(err.message().contains("decod"), "{err:?}");
        // and the server is still up
        assert!(rt.block_on(client.predict(request(&synth(3, 1, 3, 2.5), "after"))).is_ok());
    }

    #[test]
    fn a_message_over_the_size_limit_is_refused_and_the_server_stays_up() {
        let server = Local::start(&["--grpc-max-recv-bytes", "65536", "--grpc-max-send-bytes", "200000"]);
        let rt = rt();
        let mut client = rt.block_on(connect(&server.grpc));
        let big = request(&synth(400, 40, 5, 2.5), "big");
        assert!(big.encoded_len() > 65536, "{}", big.encoded_len());
        let err = rt.block_on(client.predict(big.clone())).expect_err("too large");
        assert_eq!(err.code(), Code::OutOfRange, "{err:?}");
        assert!(err.message().contains("65536"), "{err:?}");
        // an answer over the send limit: 50 pedestrians × 100 samples × 24 floats ≈ 480 kB
        let mut large_answer = request(&synth(50, 0, 5, 2.5), "large-answer");
        large_answer.num_samples = Some(100);
        large_answer.model = "linear".into();
        let err = rt.block_on(client.predict(large_answer)).expect_err("answer too large");
        assert_eq!(err.code(), Code::OutOfRange, "{err:?}");
        // on a stream, the oversize message ends the stream with the same status
        let small = request(&synth(3, 1, 3, 2.5), "small");
        let mut answers = rt.block_on(client.predict_stream(tokio_stream::iter(vec![small.clone(), big]))).expect("stream opens").into_inner();
        let first = rt.block_on(answers.message()).expect("first answer").expect("some");
        assert_eq!(first.request_id, "small");
        let err = rt.block_on(answers.message()).expect_err("oversize ends the stream");
        assert_eq!(err.code(), Code::OutOfRange);
        // still serving
        assert_eq!(rt.block_on(client.predict(small)).expect("served").into_inner().request_id, "small");
    }

    #[test]
    fn reflection_lists_and_describes_the_service() {
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
        use tonic_reflection::pb::v1::ServerReflectionRequest;
        use tonic_reflection::pb::v1alpha;
        let server = shared();
        let rt = rt();
        rt.block_on(async {
            let channel = Channel::from_shared(server.grpc.clone()).unwrap().connect().await.unwrap();
            let mut client = ServerReflectionClient::new(channel.clone());
            let ask = |m: MessageRequest| ServerReflectionRequest { host: String::new(), message_request: Some(m) };
            let reqs = vec![ask(MessageRequest::ListServices(String::new())), ask(MessageRequest::FileContainingSymbol("pedcast.v1.Predictor".into()))];
            let mut answers = client.server_reflection_info(tokio_stream::iter(reqs)).await.unwrap().into_inner();
            let list = answers.message().await.unwrap().unwrap().message_response.unwrap();
            let MessageResponse::ListServicesResponse(list) = list else { panic!("{list:?}") };
            let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
            for want in ["pedcast.v1.Predictor", "grpc.health.v1.Health", "grpc.reflection.v1.ServerReflection"] {
                assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
            }
            let file = answers.message().await.unwrap().unwrap().message_response.unwrap();
            let MessageResponse::FileDescriptorResponse(file) = file else { panic!("{file:?}") };
            let files: Vec<prost_types::FileDescriptorProto> =
                file.file_descriptor_proto.iter().map(|b| prost_types::FileDescriptorProto::decode(b.as_slice()).unwrap()).collect();
            let proto = files.iter().find(|f| f.package() == "pedcast.v1").expect("pedcast.v1 file");
            let methods: Vec<&str> = proto.service[0].method.iter().map(|m| m.name()).collect();
            assert_eq!(methods, ["Predict", "PredictStream", "ListModels", "Session"]);
            assert!(proto.dependency.iter().any(|d| d == "google/rpc/status.proto"));

            // v1alpha, for older tools
            let mut alpha = v1alpha::server_reflection_client::ServerReflectionClient::new(channel);
            let req = v1alpha::ServerReflectionRequest {
                host: String::new(),
                message_request: Some(v1alpha::server_reflection_request::MessageRequest::ListServices(String::new())),
            };
            let mut answers = alpha.server_reflection_info(tokio_stream::iter(vec![req])).await.unwrap().into_inner();
            let resp = answers.message().await.unwrap().unwrap().message_response.unwrap();
            let v1alpha::server_reflection_response::MessageResponse::ListServicesResponse(list) = resp else { panic!("{resp:?}") };
            assert!(list.service.iter().any(|s| s.name == "pedcast.v1.Predictor"));
        });
    }
}
