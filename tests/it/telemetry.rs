//! Tracing export against a real OTLP receiver: the collector's `TraceService` (opentelemetry-proto's generated
//! server, on tonic) on an ephemeral port, and the real server with `--otlp-endpoint` pointing at it. A REST and a
//! gRPC predict, each with a caller's `traceparent`, must arrive as spans of the caller's trace, children of the
//! caller's span, with the queue wait, inference and serialization below them, carrying the model and the scene
//! size; the trace id must be in the request's log lines; the last spans must be exported on the drain.

use crate::common;

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::*;
use opentelemetry_proto::tonic::collector::trace::v1::trace_service_server::{TraceService, TraceServiceServer};
use opentelemetry_proto::tonic::collector::trace::v1::{ExportTraceServiceRequest, ExportTraceServiceResponse};
use opentelemetry_proto::tonic::common::v1::any_value::Value as AnyValue;
use opentelemetry_proto::tonic::trace::v1::span::SpanKind;
use opentelemetry_proto::tonic::trace::v1::Span;
use pedcast::grpc::pb::predictor_client::PredictorClient;
use serde_json::Value;

/// What the receiver got: every span of every export call, and the service names of their resources.
#[derive(Clone, Default)]
struct Received {
    spans: Arc<Mutex<Vec<Span>>>,
    services: Arc<Mutex<Vec<String>>>,
}

#[tonic::async_trait]
impl TraceService for Received {
    async fn export(&self, request: tonic::Request<ExportTraceServiceRequest>) -> Result<tonic::Response<ExportTraceServiceResponse>, tonic::Status> {
        for rs in request.into_inner().resource_spans {
            let service =
                rs.resource.iter().flat_map(|r| &r.attributes).find(|a| a.key == "service.name").and_then(|a| text(a.value.as_ref()?.value.as_ref()?));
            self.services.lock().unwrap().extend(service);
            for ss in rs.scope_spans {
                self.spans.lock().unwrap().extend(ss.spans);
            }
        }
        Ok(tonic::Response::new(ExportTraceServiceResponse { partial_success: None }))
    }
}

fn text(v: &AnyValue) -> Option<String> {
    match v {
        AnyValue::StringValue(s) => Some(s.clone()),
        AnyValue::IntValue(i) => Some(i.to_string()),
        AnyValue::BoolValue(b) => Some(b.to_string()),
        AnyValue::DoubleValue(d) => Some(d.to_string()),
        _ => None,
    }
}

fn attr(span: &Span, key: &str) -> Option<String> {
    span.attributes.iter().find(|a| a.key == key).and_then(|a| text(a.value.as_ref()?.value.as_ref()?))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The receiver on 127.0.0.1:0, served on `rt` until the runtime is dropped.
fn receiver(rt: &tokio::runtime::Runtime) -> (Received, String) {
    let received = Received::default();
    let listener = rt.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).expect("bind");
    let addr = listener.local_addr().unwrap();
    let service = TraceServiceServer::new(received.clone());
    rt.spawn(tonic::transport::Server::builder().add_service(service).serve_with_incoming(tonic::transport::server::TcpIncoming::from(listener)));
    (received, format!("http://{addr}"))
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

/// The spans of one trace, by span id, and the one whose parent is `parent` (the caller's span).
struct Trace<'a> {
    spans: Vec<&'a Span>,
}

impl<'a> Trace<'a> {
    fn of(all: &'a [Span], trace_id: &str) -> Self {
        Trace { spans: all.iter().filter(|s| hex(&s.trace_id) == trace_id).collect() }
    }

    fn child_of(&self, parent: &str) -> Vec<&'a Span> {
        self.spans.iter().copied().filter(|s| hex(&s.parent_span_id) == parent).collect()
    }

    fn named(&self, name: &str) -> Vec<&'a Span> {
        self.spans.iter().copied().filter(|s| s.name == name).collect()
    }

    /// Whether `span` is below `ancestor`, following parents within the trace.
    fn descends(&self, span: &Span, ancestor: &Span) -> bool {
        let by_id: HashMap<String, &Span> = self.spans.iter().map(|s| (hex(&s.span_id), *s)).collect();
        let mut cur = hex(&span.parent_span_id);
        for _ in 0..16 {
            if cur == hex(&ancestor.span_id) {
                return true;
            }
            match by_id.get(&cur) {
                Some(s) => cur = hex(&s.parent_span_id),
                None => return false,
            }
        }
        false
    }

    /// The request span (the caller's child, of kind SERVER) and its queue_wait, inference and serialize spans,
    /// each checked to be below it, to end within it, and the core's to carry the model and the scene size.
    fn check(&self, caller_span: &str, name: &str, model: &str, pedestrians: usize, vehicles: usize) {
        let names: Vec<&str> = self.spans.iter().map(|s| s.name.as_str()).collect();
        let roots = self.child_of(caller_span);
        assert_eq!(roots.len(), 1, "one span whose parent is the caller's {caller_span}: {names:?}");
        let root = roots[0];
        assert_eq!(root.name, name, "{names:?}");
        assert_eq!(root.kind, SpanKind::Server as i32, "{root:?}");
        for child in ["queue_wait", "inference", "serialize"] {
            let found = self.named(child);
            assert_eq!(found.len(), 1, "one {child} span in the trace: {names:?}");
            let s = found[0];
            assert!(self.descends(s, root), "{child} is not below {name}: {names:?}");
            assert!(s.start_time_unix_nano >= root.start_time_unix_nano && s.end_time_unix_nano <= root.end_time_unix_nano, "{child} outside {name}");
            if child != "serialize" {
                assert_eq!(attr(s, "model").as_deref(), Some(model), "{s:?}");
                assert_eq!(attr(s, "pedestrians"), Some(pedestrians.to_string()), "{s:?}");
                assert_eq!(attr(s, "vehicles"), Some(vehicles.to_string()), "{s:?}");
                assert_eq!(attr(s, "samples").as_deref(), Some("20"), "{s:?}");
            }
        }
        let (queue, inference) = (self.named("queue_wait")[0], self.named("inference")[0]);
        assert!(queue.end_time_unix_nano <= inference.start_time_unix_nano, "the queue wait ends before the inference starts");
        assert!(inference.end_time_unix_nano > inference.start_time_unix_nano);
    }
}

const REST_TRACE: &str = "4bf92f3577b34da6a3ce929d0e0e4736";
const REST_CALLER: &str = "00f067aa0ba902b7";
const GRPC_TRACE: &str = "0af7651916cd43dd8448eb211c80319c";
const GRPC_CALLER: &str = "b7ad6b7169203331";
const PROBE_TRACE: &str = "11111111111111111111111111111111";
const STREAM_TRACE: &str = "5b8efff798038103d269b633813fc60c";
const STREAM_CALLER: &str = "eee19b7ec3c1b174";

#[test]
fn spans_reach_a_real_otlp_receiver_as_children_of_the_callers_traceparent() {
    let rt = rt();
    let (received, endpoint) = receiver(&rt);
    let models = linear_only_models();
    let mut server = Server::start_with_models(models.path(), &["--otlp-endpoint", &endpoint, "--log-format", "json"]);
    let scene = std::fs::read(root().join("examples/typical.json")).unwrap();
    let forecast: Value = {
        let resp = client()
            .post(server.url("/v1/predict"))
            .header("traceparent", format!("00-{REST_TRACE}-{REST_CALLER}-01"))
            .header("x-request-id", "traced-rest")
            .body(scene.clone())
            .send()
            .expect("REST predict");
        assert_eq!(resp.status(), 200);
        resp.json().unwrap()
    };
    let pedestrians = forecast["pedestrians"].as_array().unwrap().len();
    assert!(pedestrians >= 10, "{forecast}");
    // Without a traceparent: a trace of its own.
    assert_eq!(client().post(server.url("/v1/predict")).body(scene.clone()).send().unwrap().status(), 200);
    // Probes, with a traceparent even: logged, not exported.
    for path in ["/readyz", "/healthz", "/metrics"] {
        let resp = client().get(server.url(path)).header("traceparent", format!("00-{PROBE_TRACE}-{REST_CALLER}-01")).send().unwrap();
        assert_eq!(resp.status(), 200, "{path}");
    }
    let grpc_answer = rt.block_on(async {
        let mut client = PredictorClient::connect(server.grpc.clone()).await.expect("connect");
        let req: pedcast::scene::PredictRequest = pedcast::wire::json::parse(&scene).unwrap();
        let mut request = tonic::Request::new(pedcast::grpc::from_core(&req, "traced-grpc"));
        request.metadata_mut().insert("traceparent", format!("00-{GRPC_TRACE}-{GRPC_CALLER}-01").parse().unwrap());
        let answer = client.predict(request).await.expect("gRPC predict").into_inner();
        // A stream of two requests under one traceparent.
        let messages = ["stream-1", "stream-2"].map(|id| pedcast::grpc::from_core(&req, id));
        let mut request = tonic::Request::new(tokio_stream::iter(messages));
        request.metadata_mut().insert("traceparent", format!("00-{STREAM_TRACE}-{STREAM_CALLER}-01").parse().unwrap());
        let mut answers = client.predict_stream(request).await.expect("stream").into_inner();
        let mut ids = Vec::new();
        while let Some(a) = answers.message().await.expect("stream answer") {
            ids.push(a.request_id);
        }
        assert_eq!(ids, ["stream-1", "stream-2"]);
        answer
    });
    assert_eq!(grpc_answer.pedestrians.len(), pedestrians);

    // The drain exports what the batch processor still holds (its next batch would be 5 s away).
    server.terminate();
    assert!(server.wait_exit(Duration::from_secs(30)).is_some_and(|s| s.success()), "pedcast did not drain and exit 0");
    let logs = server.log_lines();
    let spans = received.spans.lock().unwrap().clone();
    println!("received {} spans: {:?}", spans.len(), spans.iter().map(|s| (s.name.as_str(), hex(&s.trace_id))).collect::<Vec<_>>());
    assert!(received.services.lock().unwrap().iter().all(|s| s == "pedcast"), "{:?}", received.services.lock().unwrap());

    let rest = Trace::of(&spans, REST_TRACE);
    rest.check(REST_CALLER, "POST /v1/predict", "linear", pedestrians, 6);
    let request = rest.child_of(REST_CALLER)[0];
    assert_eq!(attr(request, "request_id").as_deref(), Some("traced-rest"));
    assert_eq!(attr(request, "status").as_deref(), Some("200"));
    assert_eq!(attr(request, "model").as_deref(), Some("linear"));

    let grpc = Trace::of(&spans, GRPC_TRACE);
    grpc.check(GRPC_CALLER, "pedcast.v1.Predictor/Predict", "linear", pedestrians, 6);
    let message = grpc.named("predict");
    assert_eq!(message.len(), 1, "one predict span per message");
    assert_eq!(attr(message[0], "request_id").as_deref(), Some("traced-grpc"));
    assert_eq!(attr(message[0], "code").as_deref(), Some("Ok"));

    let stream = Trace::of(&spans, STREAM_TRACE);
    let call = stream.child_of(STREAM_CALLER);
    assert_eq!(call.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["pedcast.v1.Predictor/PredictStream"]);
    let mut messages: Vec<String> =
        stream.child_of(&hex(&call[0].span_id)).iter().filter(|s| s.name == "predict").filter_map(|s| attr(s, "request_id")).collect();
    messages.sort();
    assert_eq!(messages, ["stream-1", "stream-2"], "one predict span per message, under the call's span");
    assert_eq!(stream.named("inference").len(), 2);

    // The request without a traceparent: a server span that is the root of another trace.
    let others: Vec<&Span> = spans.iter().filter(|s| s.name == "POST /v1/predict" && hex(&s.trace_id) != REST_TRACE).collect();
    assert_eq!(others.len(), 1, "one root request span of its own trace");
    assert!(others[0].parent_span_id.is_empty(), "{:?}", others[0]);
    let own_trace = hex(&others[0].trace_id);
    assert!(Trace::of(&spans, &own_trace).named("inference").len() == 1);

    // The trace ids are in the request's JSON log lines (the request span's fields).
    for (trace, request_id) in [(REST_TRACE, Some("traced-rest")), (own_trace.as_str(), None)] {
        let line = logs
            .iter()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .find(|l| l["span"]["trace_id"] == trace)
            .unwrap_or_else(|| panic!("no JSON log line with trace_id {trace}:\n{}", logs.join("\n")));
        assert_eq!(line["span"]["name"], "request", "{line}");
        if let Some(id) = request_id {
            assert_eq!(line["span"]["request_id"], id, "{line}");
        }
    }
    // Probes make no noise in the export, but are logged with the trace id.
    assert!(Trace::of(&spans, PROBE_TRACE).spans.is_empty(), "probe spans exported");
    assert!(logs.iter().any(|l| l.contains(PROBE_TRACE) && l.contains("/readyz")), "{}", logs.join("\n"));
}

#[test]
fn without_an_endpoint_no_exporter_is_installed_and_the_callers_trace_id_is_still_logged() {
    let models = linear_only_models();
    let mut server = Server::start_with_models(models.path(), &[]);
    let resp = client()
        .post(server.url("/v1/predict"))
        .header("traceparent", format!("00-{REST_TRACE}-{REST_CALLER}-01"))
        .body(std::fs::read(root().join("examples/typical.json")).unwrap())
        .send()
        .unwrap();
    assert_eq!(resp.status(), 200);
    server.terminate();
    assert!(server.wait_exit(Duration::from_secs(30)).is_some());
    let logs = server.log_lines();
    assert!(logs.iter().any(|l| l.contains(&format!("trace_id={REST_TRACE}"))), "{}", logs.join("\n"));
    assert!(!logs.iter().any(|l| l.contains("OTLP")), "no exporter: {}", logs.join("\n"));
}
